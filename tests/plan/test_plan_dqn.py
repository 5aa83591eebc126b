"""DQN: a training smoke run just past learning_starts, determinism, model file errors."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from mission.errors import ModelError
from mission.plan.dqn import DqnConfig, linear_schedule, load_model, save_model, train
from mission.plan.flown import load_segment_costs


def _tiny(seed: int = 3) -> DqnConfig:
    return replace(
        DqnConfig(),
        seed=seed,
        total_timesteps=260,
        learning_starts=200,
        train_frequency=4,
        buffer_size=1000,
        batch_size=16,
        eval_every=10**9,
        hidden=32,
        conv_channels=(4, 4),
    )


def test_training_smoke_just_past_learning_starts(tmp_path: Path) -> None:
    seen = []
    out = tmp_path / "m.pt"
    net = train(
        _tiny(), load_segment_costs(), out, evaluate=lambda n: {"x": 1.0}, progress=seen.append
    )
    assert out.is_file() and out.with_suffix(".pt.ckpt").is_file()
    assert seen and seen[-1].global_step == 260 and seen[-1].eval == {"x": 1.0}
    assert seen[-1].loss == seen[-1].loss  # a gradient step happened (loss is not NaN)
    loaded, cfg, doc = load_model(out)
    assert cfg == _tiny() and doc["global_step"] == 260
    for a, b in zip(net.state_dict().values(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_same_seed_same_model(tmp_path: Path) -> None:
    costs = load_segment_costs()
    a = train(_tiny(5), costs, tmp_path / "a.pt")
    b = train(_tiny(5), costs, tmp_path / "b.pt")
    c = train(_tiny(6), costs, tmp_path / "c.pt")
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


class _Stop(Exception):
    """Ends a training run from its progress callback, as Ctrl-C would after a checkpoint."""


def test_resume_continues_the_run(tmp_path: Path) -> None:
    """A run stopped after its step-130 checkpoint and resumed ends where an unbroken run ends
    (step 260), with the saved optimiser and counters carried on, not restarted."""
    costs = load_segment_costs()
    out = tmp_path / "r.pt"
    ckpt = out.with_suffix(".pt.ckpt")
    # learning_starts 50 < 130: gradient steps happen before the stop and again after resuming.
    cfg = replace(_tiny(), eval_every=130, learning_starts=50)

    def stop_at_first_checkpoint(p: object) -> None:
        raise _Stop

    with pytest.raises(_Stop):
        train(cfg, costs, out, progress=stop_at_first_checkpoint)
    saved = torch.load(ckpt, map_location="cpu", weights_only=False)
    assert saved["global_step"] == 130

    def adam_steps(state: dict) -> set[int]:
        return {int(s["step"]) for s in state["optimizer"]["state"].values()}

    def gradient_steps(first: int, last: int, starts: int) -> int:
        return sum(1 for t in range(first, last) if t >= starts and t % cfg.train_frequency == 0)

    before = gradient_steps(0, 130, cfg.learning_starts)
    assert adam_steps(saved) == {before} and before > 0

    seen: list[int] = []
    train(cfg, costs, out, progress=lambda p: seen.append(p.global_step), resume=True)
    assert seen == [260]  # only the second half ran: no report of step 130 again
    final = torch.load(ckpt, map_location="cpu", weights_only=False)
    assert final["global_step"] == 260 and load_model(out)[2]["global_step"] == 260
    # The resumed run refills its replay memory for learning_starts steps (it is not saved),
    # then trains on: Adam's step count goes on from the saved one. A restarted optimiser
    # would count only the resumed half, a run from step 0 the whole range.
    after = gradient_steps(130, 260, 130 + cfg.learning_starts)
    assert after > 0
    assert adam_steps(final) == {before + after}
    assert final["episodes"] >= saved["episodes"]  # the episode counter goes on too

    # Resumed at the end there is nothing left to do: the model is the saved one, unchanged.
    net = train(cfg, costs, out, resume=True)
    for a, b in zip(net.state_dict().values(), final["state_dict"].values(), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ModelError, match="other settings"):
        train(replace(cfg, learning_rate=1e-3), costs, out, resume=True)


def test_epsilon_schedule() -> None:
    assert linear_schedule(1.0, 0.1, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.1, 100, 50) == pytest.approx(0.55)
    assert linear_schedule(1.0, 0.1, 100, 1000) == 0.1


def test_bad_model_files(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a torch file" * 10)
    with pytest.raises(ModelError, match="corrupt"):
        load_model(junk)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(ModelError, match="not a uavmission DQN"):
        load_model(other)
    from mission.plan.dqn import QNetwork

    cfg = _tiny()
    good = tmp_path / "good.pt"
    save_model(good, QNetwork(cfg.world, cfg.conv_channels, cfg.hidden), cfg, load_segment_costs())
    doc = torch.load(good, weights_only=True)
    doc["moves"] = doc["moves"][:6]
    torch.save(doc, tmp_path / "moves.pt")
    with pytest.raises(ModelError, match="another action set"):
        load_model(tmp_path / "moves.pt")
    doc = torch.load(good, weights_only=True)
    doc["config"]["world"]["crop_radius"] = 6  # another observation size: weights do not fit
    torch.save(doc, tmp_path / "size.pt")
    with pytest.raises(ModelError, match="does not match"):
        load_model(tmp_path / "size.pt")
