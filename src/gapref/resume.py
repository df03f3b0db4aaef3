"""What a checkpoint of a run holds, and how a resumed run picks up from it.

``training_state`` is written at the end of a vector step (every ``--checkpoint-every`` steps,
on Ctrl-C and at the end); ``restore`` reads the newest complete one back into a freshly built
run, so the loop goes on from its counters with the learner, the replay buffer, the feedback
schedule and the random state as they were.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rich.console import Console

from gapref import checkpoint
from gapref.build import Parts


@dataclass
class LoopState:
    """What the loop carries between vector steps, and a checkpoint with it."""

    counters: dict[str, int]
    recent_returns: list[float] = field(default_factory=list)
    last_eval: float = float("nan")


def training_state(parts: Parts, loop: LoopState) -> dict[str, object]:
    """Everything a resumed run needs, at the end of a vector step."""
    return parts.policy_state() | {
        "step": loop.counters["vstep"] * parts.cfg.num_envs,
        "counters": dict(loop.counters),
        "last_eval": loop.last_eval,
        "recent_returns": loop.recent_returns[-100:],
        "buffer": parts.buffer.state_dict(),
        "feedback": parts.feedback.state_dict() if parts.feedback else None,
        "rng": parts.rng.bit_generator.state,
    }


def restore(parts: Parts, loop: LoopState, console: Console) -> None:
    """Continue from the newest complete checkpoint (or from step 0, keeping every label, if
    none is usable); the metrics logged after it are dropped, to be logged again."""
    try:
        state, path = checkpoint.load(parts.rundir.checkpoints)
    except checkpoint.IncompatibleCheckpoint:
        raise  # another gapref's run: say so rather than train it again from step 0
    except checkpoint.CheckpointError as err:
        console.print(f"[yellow]{err} Starting from step 0; the store's labels are kept.")
    else:
        loop.counters.update(state["counters"])  # type: ignore[arg-type]
        loop.last_eval = float(state.get("last_eval", float("nan")))  # type: ignore[arg-type]
        loop.recent_returns.extend(state["recent_returns"])  # type: ignore[arg-type]
        parts.sac.load_state_dict(state["sac"])  # type: ignore[arg-type]
        parts.buffer.load_state_dict(state["buffer"])  # type: ignore[arg-type]
        if parts.feedback is not None:
            parts.feedback.load_state_dict(state["feedback"])  # type: ignore[arg-type]
        parts.rng.bit_generator.state = state["rng"]
        console.print(f"resuming {parts.rundir.path} from step {state['step']} ({path.name})")
    parts.rundir.truncate_metrics(loop.counters["vstep"] * parts.cfg.num_envs)
