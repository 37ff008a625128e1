"""``legmocap demo``: the whole pipeline on simulated data, as a sequence of small steps.

Each step takes the demo's state (output folder, configuration, what earlier steps wrote)
and returns what it wrote; later stages append their steps to ``STEPS``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from legmocap.config import Config
from legmocap.errors import SimulationError

__all__ = ["DemoState", "DemoStep", "STEPS", "run_demo", "step_simulate"]


@dataclass
class DemoState:
    """What the demo steps share: the output folder, the configuration and named outputs
    (e.g. ``files["session"]``, ``files["scan_ply"]``)."""

    out_dir: Path
    config: Config
    seed: int = 0
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class DemoStep:
    """One step: a title and a function state -> list of paths written."""

    title: str
    run: Callable[[DemoState], list[Path]]


def step_simulate(state: DemoState) -> list[Path]:
    """Simulate a session (thesis movement, 4 s at 30 Hz, realistic), scan and truth."""
    from legmocap.pipeline.simulate import SimulationRequest, simulate_session

    out = simulate_session(
        state.out_dir / "simulated",
        SimulationRequest(motions=("flex90",), level="realistic", fps=30.0, seed=state.seed),
        state.config,
    )
    state.files.update(
        {
            "session": out.session,
            "scan_ply": out.scan_ply,
            "scan_pp": out.scan_pp,
            "truth_flex90": out.out_dir / "truth" / "flex90.npz",
            "truth_scan": out.out_dir / "truth" / "scan.npz",
        }
    )
    state.notes.append(f"simulated trial {', '.join(out.trials)} with ground truth")
    return out.paths()


#: the demo's steps, in order (later issues append theirs)
STEPS: list[DemoStep] = [DemoStep("simulate a session, scan and truth", step_simulate)]


def run_demo(
    out_dir: str | Path,
    config: Config,
    *,
    seed: int = 0,
    steps: list[DemoStep] | None = None,
    on_step: Callable[[int, int, DemoStep], None] | None = None,
) -> DemoState:
    """Run the demo steps into a fresh ``out_dir`` (must not exist or be empty)."""
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SimulationError(f"{out}: demo output folder exists and is not empty")
    out.mkdir(parents=True, exist_ok=True)
    state = DemoState(out_dir=out, config=config, seed=seed)
    todo = STEPS if steps is None else steps
    for k, step in enumerate(todo):
        if on_step:
            on_step(k + 1, len(todo), step)
        written = step.run(state)
        for p in written:
            state.files.setdefault(str(p), Path(p))
    return state
