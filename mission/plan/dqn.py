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
    init_from: str = ""
    """warm start: a model file whose weights start the training ('' = random initial weights);
    a version-1 model's 34 vector inputs keep their weights, the 4 anchor inputs start at 0"""
    init_sha256: str = ""
    """SHA-256 of the ``init_from`` file (recorded so the start is identifiable)"""
    demo_problems: int = 0
    """DQfD: training problems solved by the exact planner, kept as demonstrations (0 = none)"""
    demo_batch: int = 16
    """DQfD: demonstration transitions added to each gradient step's batch"""
    demo_margin: float = 0.5
    """DQfD: margin l of the large-margin loss max_a [Q(s, a) + l [a != a_E]] - Q(s, a_E)"""
    demo_weight: float = 1.0
    """DQfD: weight of the large-margin loss against the TD loss"""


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
        self.mask = np.zeros((size, N_MOVES), dtype=bool)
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
        mask: NDArray[np.bool_] | None = None,
    ) -> None:
        """Store one transition (``terminated``, not ``truncated``, stops bootstrapping).

        ``mask`` (the moves allowed in ``obs``) is only needed by the large-margin loss.
        """
        i = self.pos
        if mask is not None:
            self.mask[i] = mask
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
            "mask": torch.from_numpy(self.mask[idx]),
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
def file_sha256(path: Path | str) -> str:
    """SHA-256 of a file (identifies a warm-start model)."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def warm_start(q_network: QNetwork, cfg: DqnConfig) -> None:
    """Copy a saved model's weights into ``q_network`` (``cfg.init_from``; see ``DqnConfig``).

    A version-1 model reads 34 vector entries; its first-layer weights for them are kept and
    those of the 4 anchor entries start at zero, so the warm-started network first acts exactly
    as the saved one did.
    """
    if cfg.init_sha256 and file_sha256(cfg.init_from) != cfg.init_sha256:
        raise ModelError(f"warm-start model {cfg.init_from} is not the file this run recorded")
    net, _, _ = load_model(cfg.init_from)
    state = net.state_dict()
    w = state["head.0.weight"]
    extra = q_network.vector_size - net.vector_size
    if extra > 0:
        state["head.0.weight"] = torch.cat([w, torch.zeros(w.shape[0], extra)], dim=1)
    mine = q_network.state_dict()
    if any(state[k].shape != v.shape for k, v in mine.items()):
        raise ModelError(
            f"warm-start model {cfg.init_from} has another network shape (convolution "
            "channels, hidden width or crop) than this run"
        )
    q_network.load_state_dict(state)


def large_margin_loss(
    q: torch.Tensor, action: torch.Tensor, mask: torch.Tensor, margin: float
) -> torch.Tensor:
    """DQfD's supervised loss: mean of max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E) over allowed a.

    l is ``margin`` for every move but the demonstrated one a_E (Hester et al. 2018, eq. 2).
    """
    penalty = torch.full_like(q, margin).scatter(1, action[:, None], 0.0)
    best = torch.where(mask, q + penalty, torch.full_like(q, -1e9)).max(dim=1).values
    return (best - q.gather(1, action[:, None])[:, 0]).mean()


def demo_buffer(
    cfg: DqnConfig,
    costs: SegmentCosts,
    rng: np.random.Generator,
    progress: Callable[[int, int], None] | None = None,
) -> ReplayBuffer:
    """Transitions of the exact planner's plans on ``cfg.demo_problems`` training problems.

    The problems are drawn like every training problem (map seeds >= ``HELD_OUT_SEEDS``), from
    a generator seeded by ``rng``; each plan is played in the grid world, so its rewards are the
    environment's own (``mission.plan.demos``).
    """
    from mission.plan.demos import exact_demo

    env = GridWorld(cfg.world, costs)
    obs, info = env.reset(seed=int(rng.integers(2**31 - 1)))
    plays: list[list[tuple[Any, ...]]] = []
    n_tr = 0
    for k in range(cfg.demo_problems):
        if k:
            obs, info = env.reset()
        assert env.problem is not None
        moves = exact_demo(env.problem, costs)
        if moves is None:
            continue
        play = []
        for a in moves:
            mask = info["action_mask"]
            next_obs, reward, terminated, _, info = env.step(a)
            play.append((obs, next_obs, a, reward, terminated, info["action_mask"], mask))
            obs = next_obs
            if terminated:
                break
        if info["success"]:
            plays.append(play)
            n_tr += len(play)
        if progress and ((k + 1) % 50 == 0 or k + 1 == cfg.demo_problems):
            progress(k + 1, len(plays))
    if not plays:
        raise ModelError("no demonstration could be made (the exact planner found no plan)")
    buf = ReplayBuffer(n_tr, (3, *cfg.world.crop_shape), rng)
    for play in plays:
        for tr in play:
            buf.add(*tr)
    return buf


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
    demo_progress: Callable[[int, int], None] | None = None,
    meta: dict[str, Any] | None = None,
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
        refilled, as it is not checkpointed; demonstrations are made again, identically).
    demo_progress : called with (problems tried, demonstrations kept) while they are made.
    meta : extra entries of the model file (e.g. the command that trained it).
    """
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    np_rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    env = GridWorld(cfg.world, costs)
    q_network = QNetwork(cfg.world, cfg.conv_channels, cfg.hidden)
    if cfg.init_from:
        warm_start(q_network, cfg)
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
    demos = demo_buffer(cfg, costs, np_rng, demo_progress) if cfg.demo_problems > 0 else None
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
        rb.add(obs, next_obs, action, reward, terminated, info["action_mask"], mask)
        obs = next_obs
        if terminated or truncated:
            episodes += 1
            recent = [*recent[-199:], float(info["success"])]
            obs, info = env.reset()

        # ALGO LOGIC: training
        if global_step >= learning_starts and global_step % cfg.train_frequency == 0:
            b = rb.sample(cfg.batch_size)
            n_demo = 0
            if demos is not None:
                d = demos.sample(cfg.demo_batch)
                n_demo = cfg.demo_batch
                b = {k: torch.cat([b[k], d[k]]) for k in b}
            with torch.no_grad():
                # Double DQN: the online network picks the next move, the target network rates it.
                next_a = masked_argmax(q_network(b["next_grid"], b["next_vec"]), b["next_mask"])
                next_q = target_network(b["next_grid"], b["next_vec"]).gather(1, next_a[:, None])[
                    :, 0
                ]
                td_target = b["reward"] + cfg.gamma * next_q * (1.0 - b["done"])
            q_all = q_network(b["grid"], b["vec"])
            old_val = q_all.gather(1, b["action"][:, None])[:, 0]
            loss = nn.functional.smooth_l1_loss(old_val, td_target)
            if n_demo:
                loss = loss + cfg.demo_weight * large_margin_loss(
                    q_all[-n_demo:], b["action"][-n_demo:], b["mask"][-n_demo:], cfg.demo_margin
                )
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
                    out,
                    q_network,
                    cfg,
                    costs,
                    {**(meta or {}), "global_step": done_steps, "eval": last_eval},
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
