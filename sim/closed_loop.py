"""The vehicle's closed loop as compiled kernels on flat arrays (``sim.vehicle`` wraps them).

``closed_loop_step`` is one physics step in place: eq. 25 position force, desired attitude,
finite-time attitude law, mixer, motor lag, the LGVI step (eqs. 27-28) and the floor.
``track_loop`` runs it over a whole sampled reference (offline tracking). The layout of the
state vector ``x``, the controller memory ``c`` and the parameter vector ``prm`` is defined here
once, as index constants, because numba kernels take plain arrays, not objects.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sim.control.attitude import fts_torque
from sim.control.position import collective_thrust, desired_attitude, position_force
from sim.dynamics import ground_contact, lgvi_step
from sim.mixer import mix, motor_lag
from sim.so3 import log_so3, mm, mv, rotation_angle, yaw_of

FloatArray = NDArray[np.float64]

__all__ = ["STATUS_MESSAGES", "closed_loop_step", "track_loop"]

# ---- flat state vector x (one per vehicle) ------------------------------------------------
X_POS, X_VEL, X_R, X_OM, X_ROT, X_ACC, X_GUST = 0, 3, 6, 15, 18, 22, 25
X_LANDED, X_T, X_F, X_NEWTON, X_PI = 28, 29, 30, 31, 32
NX = 35
# ---- controller memory c -------------------------------------------------------------------
C_RDP, C_OMDP, C_COUNT, C_YAWREF, C_YAWMODE, C_RD, C_ATTERR = 0, 9, 12, 13, 14, 15, 24
C_OMF, C_DOMF = 25, 28  # reference-rate filter state (Omega_d, Omegadot_d)
NC = 31
YAW_NONE, YAW_ABS, YAW_RATE, YAW_HOLD = 0.0, 1.0, 2.0, 3.0
# ---- parameter vector prm ------------------------------------------------------------------
PM_M, PM_G, PM_H, PM_FMAX, PM_AUP, PM_ADOWN, PM_FLOOR, PM_CRD, PM_CBD = range(9)
PM_WIND, PM_GSTD, PM_GA = 9, 12, 13
PM_P, PM_KAPPA, PM_KP, PM_EPS, PM_TILT, PM_PEMAX, PM_MINV, PM_OMDMAX, PM_DOMDMAX = range(14, 23)
PM_EPSPSI, PM_FCOLMAX, PM_VEMAX, PM_REFW, PM_FCOLMIN = 23, 24, 25, 26, 27
NPRM = 28
# ---- kernel status codes -------------------------------------------------------------------
ST_OK, ST_NEWTON, ST_NONFINITE, ST_SETPOINT = 0, 1, 2, 3


@njit(cache=True)
def _clip_norm(v: FloatArray, vmax: float) -> FloatArray:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n > vmax:
        return v * (vmax / n)
    return v


@njit(cache=True)
def closed_loop_step(
    x: FloatArray,
    c: FloatArray,
    sp: FloatArray,
    armed: bool,
    gust_noise: FloatArray,
    prm: FloatArray,
    J: FloatArray,
    Jinv: FloatArray,
    L: FloatArray,
    K: FloatArray,
    P: FloatArray,
    Lv: FloatArray,
    A: FloatArray,
    Ainv: FloatArray,
) -> int:
    """One closed-loop step in place: control at k, mixer, motor lag, LGVI to k+1, ground.

    Returns a status code (``ST_*``). Unless it is ``ST_OK`` the rigid-body state (pose,
    velocities, rotors, time) stays at the last good step; controller memory may have advanced.
    """
    m = prm[PM_M]
    g = prm[PM_G]
    h = prm[PM_H]
    pos = x[X_POS : X_POS + 3].copy()
    vel = x[X_VEL : X_VEL + 3].copy()
    R = x[X_R : X_R + 9].copy().reshape(3, 3)
    Om = x[X_OM : X_OM + 3].copy()
    Pi = x[X_PI : X_PI + 3].copy()
    rotors = x[X_ROT : X_ROT + 4].copy()

    # ---- control (eq. 25, desired attitude, finite-time attitude law) ----
    cmd = np.zeros(4)
    if armed:
        Fd, ok = position_force(
            pos, vel, sp, m, g, P, Lv, prm[PM_PEMAX], prm[PM_VEMAX], prm[PM_TILT], prm[PM_MINV]
        )
        if not ok:
            return ST_SETPOINT
        mode = c[C_YAWMODE]
        if math.isfinite(sp[9]):
            c[C_YAWREF] = sp[9]
            c[C_YAWMODE] = YAW_ABS
        elif math.isfinite(sp[10]):
            if mode == YAW_NONE:
                c[C_YAWREF] = yaw_of(R)
            c[C_YAWREF] += sp[10] * h
            c[C_YAWMODE] = YAW_RATE
        else:
            if mode != YAW_HOLD:
                c[C_YAWREF] = yaw_of(R)
            c[C_YAWMODE] = YAW_HOLD
        Rdp = c[C_RDP : C_RDP + 9].copy().reshape(3, 3)
        Rd = desired_attitude(Fd, c[C_YAWREF], Rdp)
        # Headroom: full collective would leave no differential thrust for roll/pitch.
        # Floor (ControllerGains.collective_min_fraction): tilted away from F_d the projection
        # is 0 and the mixer would have no differential thrust left to right the vehicle.
        f = min(max(collective_thrust(R, Fd), prm[PM_FCOLMIN]), prm[PM_FCOLMAX])
        # Omega_d, Omegadot_d by backward differences of R_d (SIM_NOTES §1.2); the first samples
        # are 0 (the first Omegadot_d would be Omega_d / h, a spike: pitfall 10).
        Omd = np.zeros(3)
        dOmd = np.zeros(3)
        count = c[C_COUNT]
        if count >= 1.0:
            Omd = _clip_norm(log_so3(mm(Rdp.T, Rd)) / h, prm[PM_OMDMAX])
        if count >= 2.0:
            dOmd = _clip_norm((Omd - c[C_OMDP : C_OMDP + 3]) / h, prm[PM_DOMDMAX])
        Omd_raw = Omd.copy()
        w = prm[PM_REFW]
        if w > 0.0:
            # Sampled reference (``Vehicle.reference_period_s``): R_d steps at each sample, so
            # the one-step differences are spikes. A critically damped second-order filter
            # (natural frequency w = 1 / period) turns them into the sample period's mean rate
            # and gives Omegadot_d as its exact derivative (no second differencing).
            Omf = c[C_OMF : C_OMF + 3].copy()
            dOmf = c[C_DOMF : C_DOMF + 3].copy()
            if count < 1.0:
                Omf[:] = 0.0
                dOmf[:] = 0.0
            dOmf += h * (w * w * (Omd_raw - Omf) - 2.0 * w * dOmf)  # semi-implicit Euler
            Omf += h * dOmf
            c[C_OMF : C_OMF + 3] = Omf
            c[C_DOMF : C_DOMF + 3] = dOmf
            Omd = Omf
            dOmd = _clip_norm(dOmf, prm[PM_DOMDMAX])
        tau = fts_torque(
            R,
            Om,
            Rd,
            Omd,
            dOmd,
            J,
            L,
            K,
            prm[PM_P],
            prm[PM_KAPPA],
            prm[PM_KP],
            prm[PM_EPS],
            prm[PM_EPSPSI],
        )
        cmd = mix(f, tau, Ainv, prm[PM_FMAX])
        c[C_RDP : C_RDP + 9] = Rd.ravel()
        c[C_RD : C_RD + 9] = Rd.ravel()
        c[C_OMDP : C_OMDP + 3] = Omd_raw
        c[C_COUNT] = min(count + 1.0, 2.0)
        c[C_ATTERR] = rotation_angle(mm(Rd.T, R))
    else:
        # Disarmed: rotors spin down; the controller restarts from scratch when re-armed.
        c[C_COUNT] = 0.0
        c[C_YAWMODE] = YAW_NONE
        c[C_ATTERR] = 0.0

    # ---- rotors: first-order lag, then the wrench they actually produce ----
    rotors = motor_lag(rotors, cmd, prm[PM_AUP], prm[PM_ADOWN])
    wrench = mv(A, rotors)
    f_act = wrench[0]
    M = wrench[1:4].copy()

    # ---- aerodynamic disturbances (only if enabled: coefficients are 0 otherwise) ----
    F_ext = np.zeros(3)
    if prm[PM_GSTD] > 0.0:
        a = prm[PM_GA]
        b = prm[PM_GSTD] * math.sqrt(1.0 - a * a)
        for i in range(3):
            x[X_GUST + i] = a * x[X_GUST + i] + b * gust_noise[i]
    if prm[PM_CBD] > 0.0 or prm[PM_CRD] > 0.0:
        vrel = vel - prm[PM_WIND : PM_WIND + 3] - x[X_GUST : X_GUST + 3]
        r3 = R[:, 2].copy()
        vpar = r3 * (r3[0] * vrel[0] + r3[1] * vrel[1] + r3[2] * vrel[2])
        F_ext = -prm[PM_CBD] * vrel - prm[PM_CRD] * (f_act / (m * g)) * (vrel - vpar)

    # ---- LGVI step (eqs. 27-28 + rotational part) and the floor ----
    pos1, vel1, R1, Pi1, iters = lgvi_step(pos, vel, R, Pi, f_act, M, F_ext, m, g, J, Jinv, h)
    if iters < 0:
        return ST_NEWTON
    landed = ground_contact(pos1, vel1, R1, Pi1, f_act, m, g, prm[PM_FLOOR])
    Om1 = mv(Jinv, Pi1)
    acc = (vel1 - vel) / h
    for arr in (pos1, vel1, Om1, acc, rotors):
        for i in range(arr.shape[0]):
            if not math.isfinite(arr[i]):
                return ST_NONFINITE
    for i in range(3):
        for j in range(3):
            if not math.isfinite(R1[i, j]):
                return ST_NONFINITE
    x[X_POS : X_POS + 3] = pos1
    x[X_VEL : X_VEL + 3] = vel1
    x[X_R : X_R + 9] = R1.ravel()
    x[X_OM : X_OM + 3] = Om1
    x[X_PI : X_PI + 3] = Pi1
    x[X_ROT : X_ROT + 4] = rotors
    x[X_ACC : X_ACC + 3] = acc
    x[X_LANDED] = 1.0 if landed else 0.0
    x[X_T] += h
    x[X_F] = f_act
    x[X_NEWTON] = iters
    return ST_OK


@njit(cache=True)
def track_loop(
    x: FloatArray,
    c: FloatArray,
    sps: FloatArray,
    gust_noise: FloatArray,
    prm: FloatArray,
    J: FloatArray,
    Jinv: FloatArray,
    L: FloatArray,
    K: FloatArray,
    P: FloatArray,
    Lv: FloatArray,
    A: FloatArray,
    Ainv: FloatArray,
    out_x: FloatArray,
    out_c: FloatArray,
) -> tuple[int, int]:
    """Run ``len(sps)`` armed closed-loop steps; record x and c after each. -> (status, step)."""
    for k in range(sps.shape[0]):
        st = closed_loop_step(x, c, sps[k], True, gust_noise[k], prm, J, Jinv, L, K, P, Lv, A, Ainv)
        if st != ST_OK:
            return st, k
        out_x[k] = x
        out_c[k] = c
    return ST_OK, sps.shape[0]


STATUS_MESSAGES = {
    ST_NEWTON: "the LGVI Newton solve did not converge (body rate too large for the step?)",
    ST_NONFINITE: "the simulated state became non-finite",
}
