"""Double DQN over the grid world, shaped like cleanrl's ``dqn.py``: read it top to bottom.

Components (paper Sec. II-B, Fig. 2): a convolutional Q-network over the egocentric obstacle /
goal / visited crop plus the goal-offset and previous-move vector, a replay buffer, a target
network, double-DQN targets (van Hasselt et al. 2016), a linear epsilon schedule and action
masking (moves into obstacles and visited cells are never taken nor used in targets).

Determinism: ``train`` seeds numpy, torch and the environment from ``DqnConfig.seed`` and runs
torch single-threaded with deterministic algorithms, so one seed gives one model.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from mission.errors import ModelError
from mission.maps.grid import MOVES, N_MOVES
from mission.plan.flown import SegmentCosts
from mission.plan.gridworld import VECTOR_SIZE, GridWorld, Problem, WorldConfig

MODEL_FORMAT = "uavmission.dqn"
MODEL_VERSION = 2  # 2: flown-cost rewards, anchor in the observation (38-vector)
#: Model versions this code reads, and the observation vector each expects (version 1 models
#: predate the anchor entries and read the first 34 entries, which mean what they meant).
VECTOR_SIZES = {1: 34, 2: VECTOR_SIZE}


@dataclass(frozen=True, slots=True)
class DqnConfig:
    """Every knob of the learner (saved in the model file)."""

    seed: int = 1
    """seed of numpy, torch and the environment"""
    total_timesteps: int = 300_000
    """environment steps to train for"""
    learning_rate: float = 5e-4
    """Adam learning rate"""
    buffer_size: int = 100_000
    """replay memory size, transitions"""
    gamma: float = 0.99
    """discount factor"""
    tau: float = 1.0
    """target network update rate (1.0 = hard copy)"""
    target_network_frequency: int = 1000
    """environment steps between target network updates"""
    batch_size: int = 64
    """transitions per gradient step"""
    start_e: float = 1.0
    """initial exploration probability"""
    end_e: float = 0.03
    """final exploration probability"""
    exploration_fraction: float = 0.4
    """fraction of total_timesteps over which epsilon falls from start_e to end_e"""
    learning_starts: int = 5_000
    """environment steps collected before learning begins"""
    train_frequency: int = 4
    """environment steps between gradient steps"""
    max_grad_norm: float = 10.0
    """gradient clipping"""
    conv_channels: tuple[int, int] = (32, 32)
    """channels of the two convolutions (the second has stride 2)"""
    hidden: int = 256
    """width of the fully connected layer"""
    eval_every: int = 20_000
    """environment steps between held-out evaluations (and checkpoints)"""
    eval_maps: int = 50
    """held-out random maps per periodic evaluation"""
    world: WorldConfig = field(default_factory=WorldConfig)
    """the grid world (map size, density, crop, rewards)"""


class QNetwork(nn.Module):
    """Q(s, .) for the 26 moves: convolutions over the crop, then an MLP with the vector.

    The crop's D layers are stacked as channels of 2D convolutions over (N, E): the crop is
    only 7 cells high, and torch's CPU 2D convolutions are several times faster than 3D ones,
    which is what lets training fit in minutes on two cores.
    """

    def __init__(
        self,
        world: WorldConfig,
        conv_channels: tuple[int, int],
        hidden: int,
        vector_size: int = VECTOR_SIZE,
    ) -> None:
        super().__init__()
        self.vector_size = vector_size
        c1, c2 = conv_channels
        _, _, nz = world.crop_shape
        self.conv = nn.Sequential(
            nn.Conv2d(3 * nz, c1, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(c1, c2, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.conv(torch.zeros(1, 3 * nz, *world.crop_shape[:2])).shape[1]
        self.head = nn.Sequential(
            nn.Linear(n_flat + vector_size, hidden),
            nn.ReLU(),
            nn.Linear(hidden, N_MOVES),
        )

    def forward(self, grid: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
        """(B, 3, X, Y, Z), (B, 38) -> (B, 26) (a version-1 model reads the first 34)."""
        b, c, x, y, z = grid.shape
        planes = grid.permute(0, 1, 4, 2, 3).reshape(b, c * z, x, y)
        return self.head(torch.cat([self.conv(planes), vec[:, : self.vector_size]], dim=1))


def masked_argmax(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Greedy action among allowed ones (rows with no allowed action return 0)."""
    return torch.where(mask, q, torch.full_like(q, -1e9)).argmax(dim=1)


class ReplayBuffer:
    """Uniform replay; grid observations are stored bit-packed (they are 0/1)."""

    def __init__(self, size: int, grid_shape: tuple[int, ...], rng: np.random.Generator) -> None:
        self.size = size
        self.grid_shape = grid_shape
        n_bits = int(np.prod(grid_shape))
        n_bytes = (n_bits + 7) // 8
        self.grid = np.zeros((size, n_bytes), dtype=np.uint8)
        self.next_grid = np.zeros((size, n_bytes), dtype=np.uint8)
        self.vec = np.zeros((size, VECTOR_SIZE), dtype=np.float32)
        self.next_vec = np.zeros((size, VECTOR_SIZE), dtype=np.float32)
        self.next_mask = np.zeros((size, N_MOVES), dtype=bool)
        self.action = np.zeros(size, dtype=np.int64)
        self.reward = np.zeros(size, dtype=np.float32)
        self.done = np.zeros(size, dtype=np.float32)
        self.pos = 0
        self.full = False
        self.rng = rng

    def add(
        self,
        obs: tuple[NDArray[np.float32], NDArray[np.float32]],
        next_obs: tuple[NDArray[np.float32], NDArray[np.float32]],
        action: int,
        reward: float,
        terminated: bool,
        next_mask: NDArray[np.bool_],
    ) -> None:
        """Store one transition (``terminated``, not ``truncated``, stops bootstrapping)."""
        i = self.pos
        self.grid[i] = np.packbits(obs[0].astype(bool).ravel())
        self.next_grid[i] = np.packbits(next_obs[0].astype(bool).ravel())
        self.vec[i], self.next_vec[i] = obs[1], next_obs[1]
        self.action[i], self.reward[i], self.done[i] = action, reward, float(terminated)
        self.next_mask[i] = next_mask
        self.pos = (i + 1) % self.size
        self.full = self.full or self.pos == 0

    def _unpack(self, packed: NDArray[np.uint8]) -> torch.Tensor:
        n = int(np.prod(self.grid_shape))
        bits = np.unpackbits(packed, axis=1, count=n).astype(np.float32)
        return torch.from_numpy(bits.reshape(len(packed), *self.grid_shape))

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        """A uniform batch of stored transitions as tensors."""
        idx = self.rng.integers(0, self.size if self.full else self.pos, size=batch_size)
        return {
            "grid": self._unpack(self.grid[idx]),
            "vec": torch.from_numpy(self.vec[idx]),
            "next_grid": self._unpack(self.next_grid[idx]),
            "next_vec": torch.from_numpy(self.next_vec[idx]),
            "next_mask": torch.from_numpy(self.next_mask[idx]),
            "action": torch.from_numpy(self.action[idx]),
            "reward": torch.from_numpy(self.reward[idx]),
            "done": torch.from_numpy(self.done[idx]),
        }


def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    """Epsilon at step t: linear from start_e to end_e over ``duration`` steps, then flat."""
    slope = (end_e - start_e) / max(duration, 1)
    return max(slope * t + start_e, end_e)


# -- greedy rollout (used by evaluation and by the planner) ------------------------------------
def greedy_rollout(
    q_network: QNetwork, world: WorldConfig, costs: SegmentCosts, problem: Problem
) -> tuple[list[int], bool]:
    """Play the greedy masked policy on a problem; returns (moves, reached_goal)."""
    env = GridWorld(world, costs)
    obs, info = env.reset(options={"problem": problem})
    moves: list[int] = []
    with torch.no_grad():
        while True:
            mask = info["action_mask"]
            if not mask.any():
                return moves, False
            q = q_network(torch.from_numpy(obs[0][None]), torch.from_numpy(obs[1][None]))
            a = int(masked_argmax(q, torch.from_numpy(mask[None]))[0])
            obs, _, terminated, truncated, info = env.step(a)
            moves.append(a)
            if info["success"]:
                return moves, True
            if terminated or truncated:
                return moves, False


# -- model files ------------------------------------------------------------------------------
def save_model(
    path: Path,
    q_network: QNetwork,
    cfg: DqnConfig,
    costs: SegmentCosts,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write a model file: weights, configs, move set and cost table identity."""
    doc = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "moves": MOVES.tolist(),
        "config": _plain(asdict(cfg)),
        "cost_source": costs.source,
        "state_dict": {k: v.detach().clone() for k, v in q_network.state_dict().items()},
    }
    doc.update(extra or {})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(doc, tmp)
    tmp.replace(path)


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [_plain(v) for v in x]
    return x


def config_from_dict(doc: dict[str, Any]) -> DqnConfig:
    """Rebuild a ``DqnConfig`` saved by ``save_model``."""
    d = dict(doc)
    w = dict(d.pop("world"))
    w["shapes"] = tuple(w["shapes"])
    d["conv_channels"] = tuple(d["conv_channels"])
    return DqnConfig(**d, world=WorldConfig(**w))


def load_model(path: Path | str) -> tuple[QNetwork, DqnConfig, dict[str, Any]]:
    """Load a model file; ``ModelError`` (one line) if it is missing, corrupt or incompatible."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"model file {p} does not exist; train one with `uavmission train`")
    try:
        doc = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a damaged file
        raise ModelError(
            f"model file {p} is corrupt or not a torch file ({type(err).__name__})"
        ) from None
    if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
        raise ModelError(f"model file {p} is not a uavmission DQN model")
    if doc.get("version") not in VECTOR_SIZES:
        raise ModelError(
            f"model file {p} has version {doc.get('version')}, expected one of "
            f"{sorted(VECTOR_SIZES)}"
        )
    if doc.get("moves") != MOVES.tolist():
        raise ModelError(
            f"model file {p} was trained for another action set (expected the 26 unit moves)"
        )
    try:
        cfg = config_from_dict(doc["config"])
        net = QNetwork(cfg.world, cfg.conv_channels, cfg.hidden, VECTOR_SIZES[doc["version"]])
        net.load_state_dict(doc["state_dict"])
    except (KeyError, TypeError, RuntimeError, ValueError) as err:
        raise ModelError(
            f"model file {p} does not match this network: {str(err).splitlines()[0]}"
        ) from None
    net.eval()
    return net, cfg, doc


# -- training ---------------------------------------------------------------------------------
@dataclass(slots=True)
class TrainProgress:
    """What ``train`` reports to its callback."""

    global_step: int
    episodes: int
    success_rate: float
    loss: float
    epsilon: float
    steps_per_s: float
    eval: dict[str, float] | None = None


def train(
    cfg: DqnConfig,
    costs: SegmentCosts,
    out: Path,
    evaluate: Callable[[QNetwork], dict[str, float]] | None = None,
    progress: Callable[[TrainProgress], None] | None = None,
    resume: bool = False,
) -> QNetwork:
    """Train a double DQN on random maps; checkpoint to ``out`` (``out`` + ``.ckpt`` for resume).

    Parameters
    ----------
    cfg : the learner's settings.
    costs : move cost table (rewards).
    out : the model file: at each evaluation, the checkpoint with the lowest validation
        ``score`` so far (when ``evaluate`` returns one; otherwise the latest).
    evaluate : validation called every ``cfg.eval_every`` steps and at the end; a ``"score"``
        entry (lower is better) selects the checkpoint that ``out`` keeps.
    progress : called about every 1000 steps.
    resume : continue from ``out.ckpt`` (weights, optimiser, counters; the replay memory is
        refilled, as it is not checkpointed).
    """
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    np_rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    env = GridWorld(cfg.world, costs)
    q_network = QNetwork(cfg.world, cfg.conv_channels, cfg.hidden)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=cfg.learning_rate)
    start_step = 0
    episodes = 0
    ckpt = out.with_suffix(out.suffix + ".ckpt")
    if resume:
        if not ckpt.is_file():
            raise ModelError(f"cannot resume: checkpoint {ckpt} does not exist")
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        if state.get("config") != _plain(asdict(cfg)):
            raise ModelError(f"cannot resume: {ckpt} was written with other settings")
        q_network.load_state_dict(state["state_dict"])
        optimizer.load_state_dict(state["optimizer"])
        start_step, episodes = int(state["global_step"]), int(state["episodes"])
        np_rng = state["np_rng"]
        torch.set_rng_state(state["torch_rng"])
    target_network = copy.deepcopy(q_network)
    rb = ReplayBuffer(cfg.buffer_size, (3, *cfg.world.crop_shape), np_rng)
    learning_starts = start_step + cfg.learning_starts if resume else cfg.learning_starts

    obs, info = env.reset(seed=int(np_rng.integers(2**31 - 1)))
    recent: list[float] = []
    loss_value = float("nan")
    t0 = time.perf_counter()
    last_eval: dict[str, float] | None = None
    best_score = float("inf")
    for global_step in range(start_step, cfg.total_timesteps):
        # ALGO LOGIC: epsilon-greedy among the allowed moves
        epsilon = linear_schedule(
            cfg.start_e, cfg.end_e, int(cfg.exploration_fraction * cfg.total_timesteps), global_step
        )
        mask = info["action_mask"]
        if np_rng.random() < epsilon:
            action = int(np_rng.choice(np.flatnonzero(mask)))
        else:
            with torch.no_grad():
                q = q_network(torch.from_numpy(obs[0][None]), torch.from_numpy(obs[1][None]))
            action = int(masked_argmax(q, torch.from_numpy(mask[None]))[0])

        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, next_obs, action, reward, terminated, info["action_mask"])
        obs = next_obs
        if terminated or truncated:
            episodes += 1
            recent = [*recent[-199:], float(info["success"])]
            obs, info = env.reset()

        # ALGO LOGIC: training
        if global_step >= learning_starts and global_step % cfg.train_frequency == 0:
            b = rb.sample(cfg.batch_size)
            with torch.no_grad():
                # Double DQN: the online network picks the next move, the target network rates it.
                next_a = masked_argmax(q_network(b["next_grid"], b["next_vec"]), b["next_mask"])
                next_q = target_network(b["next_grid"], b["next_vec"]).gather(1, next_a[:, None])[
                    :, 0
                ]
                td_target = b["reward"] + cfg.gamma * next_q * (1.0 - b["done"])
            old_val = q_network(b["grid"], b["vec"]).gather(1, b["action"][:, None])[:, 0]
            loss = nn.functional.smooth_l1_loss(old_val, td_target)
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(q_network.parameters(), cfg.max_grad_norm)
            optimizer.step()
            loss_value = float(loss.detach())

        if global_step % cfg.target_network_frequency == 0:
            for tp, qp in zip(target_network.parameters(), q_network.parameters(), strict=True):
                tp.data.copy_(cfg.tau * qp.data + (1.0 - cfg.tau) * tp.data)

        done_steps = global_step + 1
        is_eval = done_steps % cfg.eval_every == 0 or done_steps == cfg.total_timesteps
        if is_eval:
            q_network.eval()
            last_eval = evaluate(q_network) if evaluate else None
            q_network.train()
            score = float((last_eval or {}).get("score", -np.inf))
            if score <= best_score or not np.isfinite(score):
                best_score = score
                save_model(
                    out, q_network, cfg, costs, {"global_step": done_steps, "eval": last_eval}
                )
            torch.save(
                {
                    "config": _plain(asdict(cfg)),
                    "state_dict": q_network.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "global_step": done_steps,
                    "episodes": episodes,
                    "np_rng": np_rng,
                    "torch_rng": torch.get_rng_state(),
                },
                ckpt,
            )
        if progress and (done_steps % 1000 == 0 or is_eval):
            rate = (done_steps - start_step) / max(time.perf_counter() - t0, 1e-9)
            progress(
                TrainProgress(
                    done_steps,
                    episodes,
                    float(np.mean(recent)) if recent else 0.0,
                    loss_value,
                    epsilon,
                    rate,
                    last_eval if is_eval else None,
                )
            )
    q_network.eval()
    return q_network
