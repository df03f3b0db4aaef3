"""The ``gapref`` command: ``train``, ``label``, ``eval``, ``export``, ``reproduce``, ``plot``.

Bad values a user can give are caught here, at the edge, and answered with one sentence on
stderr and exit status 2; nothing is written for a rejected command.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Union

import numpy as np
import tyro

from gapref.checkpoint import CheckpointError, check_not_torch_era, torch_era_error
from gapref.commands import EvalConfig, LabelConfig, PlotConfig, ReproduceConfig
from gapref.errors import ConfigError
from gapref.export import ExportConfig
from gapref.jaxsetup import configure_jax
from gapref.rundir import PREFS, RunDir

if TYPE_CHECKING:
    from gapref.config import TrainConfig


def _fail(message: str, code: int = 2) -> int:
    print(f"gapref: error: {message}", file=sys.stderr)
    return code


def train(cfg: TrainConfig, resume: bool = False) -> int:
    configure_jax(cfg.threads)  # before JAX is imported
    from gapref.config import run_dir
    from gapref.data.store import StoreError
    from gapref.metrics import NumericalError
    from gapref.train import run  # heavy imports (JAX, MuJoCo) only once the flags are good

    out = run_dir(cfg)
    try:
        summary = run(cfg, resume=resume)
    except ConfigError as err:  # another process trains in the same directory
        return _fail(str(err))
    except NumericalError as err:
        return _fail(f"numerical fault: {err}", code=3)
    except (StoreError, CheckpointError) as err:
        return _fail(str(err))
    except OSError as err:
        where = err.filename or out
        return _fail(
            f"cannot write to {where} ({err.strerror or err}); free space or fix the "
            f"permissions, then continue with gapref train --resume {out}."
        )
    except KeyboardInterrupt:
        print(
            f"gapref: interrupted; a checkpoint and every label are kept; continue with "
            f"gapref train --resume {out}",
            file=sys.stderr,
        )
        return 130
    labels = ", ".join(f"{k} {v}" for k, v in summary.labels.items()) or "none"
    print(
        f"final true return {summary.final_return:.1f}; labels: {labels}; "
        f"human time billed {summary.human_seconds / 60:.1f} min; "
        f"wall time {summary.wall_seconds / 60:.1f} min"
    )
    _policy_pictures(summary.run_dir, cfg.env)
    from gapref.experiments.report import write_report

    print(f"report: {write_report(summary.run_dir)}")
    return 0


def _policy_pictures(run: Path, env_id: str) -> None:
    """The final policy's saved episode as the report's clip and strip of frames; a run
    whose clip cannot be drawn (no OpenGL) keeps its report without one."""
    from gapref.render import policy_pictures

    if note := policy_pictures(RunDir(run), env_id):
        print(f"gapref: note: {note}", file=sys.stderr)


def evaluate(cfg: EvalConfig) -> int:
    ckpt = RunDir(cfg.run).checkpoint(cfg.checkpoint)
    if not cfg.run.is_dir():
        return _fail(
            f"run directory {cfg.run} does not exist; pass the --out of a gapref train run."
        )
    if not ckpt.is_file():
        if ckpt.with_suffix(".pt").is_file():
            return _fail(str(torch_era_error(ckpt.with_suffix(".pt"))))
        return _fail(
            f"{ckpt} does not exist; the run has no checkpoint named {cfg.checkpoint!r} "
            f"(has it finished?)."
        )
    if cfg.episodes <= 0:
        return _fail(f"--episodes {cfg.episodes} is not accepted; it must be a positive integer.")
    configure_jax(1)  # before JAX is imported
    from gapref.behaviours import resolve
    from gapref.build import load_policy
    from gapref.envs import make_env
    from gapref.evaluation import evaluate as run_episodes
    from gapref.metrics import EVAL_ENV_MEAN, EVAL_LENGTH, EVAL_MEAN, EVAL_MEASURE, EVAL_STD

    saved = RunDir(cfg.run).read_config()
    env_id = saved["env"]
    behaviour = resolve(
        saved.get("behaviour"), saved.get("behaviour_fn"), env_id, saved.get("task")
    )
    try:
        sac = load_policy(cfg.run, cfg.checkpoint)
    except CheckpointError as err:
        return _fail(str(err))
    except Exception as err:  # a torn or corrupt file
        return _fail(
            f"{ckpt} is not a usable gapref policy checkpoint ({type(err).__name__}: "
            f"{err}); try --checkpoint final or previous."
        )
    env = make_env(env_id, behaviour=behaviour)
    states: list[np.ndarray] = []
    metrics = run_episodes(sac, env, cfg.episodes, cfg.seed, record=states)
    env.close()
    scored = f"{behaviour.name} score" if behaviour else "true return"
    print(
        f"{env_id}: {scored} {metrics[EVAL_MEAN]:.1f} ± {metrics[EVAL_STD]:.1f} over "
        f"{cfg.episodes} episodes (mean length {metrics[EVAL_LENGTH]:.0f})"
    )
    if behaviour is not None:
        print(
            f"{behaviour.measure}: {metrics[EVAL_MEASURE]:.2f}; the env's own return "
            f"{metrics[EVAL_ENV_MEAN]:.1f}"
        )
    if cfg.video is not None:
        from gapref.render import ClipRenderer

        with ClipRenderer(env_id) as renderer:
            renderer.write_mp4(np.stack(states), cfg.video)
        print(f"video of the first episode ({len(states)} steps): {cfg.video}")
    return 0


def label(cfg: LabelConfig) -> int:
    run = RunDir(cfg.run)
    if not run.prefs.is_file():
        return _fail(f"{cfg.run} holds no {PREFS}; pass the directory of a gapref train run.")
    from gapref.behaviours import task_sentence
    from gapref.web.app import serve

    page = cfg.page
    page.check()
    try:
        saved = run.read_config()
    except (FileNotFoundError, ValueError) as err:
        return _fail(f"{cfg.run} is not a gapref run that can be labeled: {err}")
    task = page.task or task_sentence(
        saved.get("task"), saved.get("behaviour"), saved.get("behaviour_fn"), str(saved["env"])
    )
    serve(
        cfg.run,
        host=page.host,
        port=page.port,
        task=task,
        allow_remote=page.allow_remote,
        second_opinions=page.second_opinions,
    )
    return 0


def export(cfg: ExportConfig) -> int:
    from gapref.data.store import StoreError
    from gapref.export import check_export, export_labels

    fmt = check_export(cfg.run, cfg.out, cfg.format, cfg.overwrite)
    try:
        summary = export_labels(cfg.run, cfg.out, fmt)
    except StoreError as err:
        return _fail(str(err))
    except OSError as err:
        return _fail(f"cannot write {err.filename or cfg.out} ({err.strerror or err}).")
    second = f" and {summary.second_opinions} second opinions" if summary.second_opinions else ""
    print(
        f"wrote {summary.labels} labels ({summary.active} active, the rest undone){second} of "
        f"{cfg.run} to {summary.path} ({fmt})"
    )
    return 0


def reproduce_grid(cfg: ReproduceConfig) -> int:
    from gapref.experiments.reproduce import CellsFailed, reproduce, status

    if cfg.status:
        status(cfg)
        return 0
    try:
        outputs = reproduce(cfg)
    except CellsFailed as err:
        return _fail(str(err), code=1)
    except KeyboardInterrupt:
        print(
            f"gapref: interrupted; finished cells are kept; run the same command to go on "
            f"(into {cfg.out}).",
            file=sys.stderr,
        )
        return 130
    print("\n".join(str(p) for p in outputs))
    return 0


def plot_grid(cfg: PlotConfig) -> int:
    run = RunDir(cfg.grid)
    if run.config.is_file():  # one run's folder: its report (and pictures) again
        from gapref.experiments.report import write_report

        try:
            env_id = run.read_config().get("env")
            if env_id and not run.policy_strip.is_file():
                _policy_pictures(run.path, str(env_id))
            print(write_report(run.path))
        except (FileNotFoundError, ValueError) as err:  # a file named, with its bad line
            return _fail(f"no report for {run.path}: {err}")
        return 0
    from gapref.experiments.aggregate import find_cells, write_outputs

    if not cfg.grid.is_dir():
        return _fail(f"{cfg.grid} is not a directory; pass the --out of gapref reproduce.")
    if not find_cells(cfg.grid):
        return _fail(
            f"{cfg.grid} holds no runs; expected run directories at "
            f"{cfg.grid}/<env>/<method>/s<seed>."
        )
    outputs = write_outputs(cfg.grid, allow_mixed_versions=cfg.allow_mixed_versions)
    print("\n".join(str(p) for p in outputs))
    return 0


def _train_defaults(argv: list[str]) -> TrainConfig:
    """The defaults of ``gapref train``: the presets its --nets, --learner and --method name
    (:data:`gapref.presets.PERSON_METHOD` for ``--teacher web`` without a --method), what its
    --env implies (:func:`gapref.config.env_defaults`), and the env of the behaviour its
    --behaviour names (the flags given win, as tyro parses them over these)."""
    from gapref.config import train_config

    if not argv or argv[0] != "train":
        return train_config()
    chooser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    for flag in ("--method", "--nets", "--learner", "--behaviour", "--teacher", "--env"):
        chooser.add_argument(flag)
    chooser.add_argument("--segment-length", type=int)
    chosen, _ = chooser.parse_known_args(argv[1:])
    return train_config(**{k: v for k, v in vars(chosen).items() if v is not None})


#: The commands that need no learner: each parsed alone, so that none of them imports JAX
#: before it runs (``gapref --help`` still lists them with the rest).
LIGHT: dict[str, tuple[type, Any]] = {
    "export": (ExportConfig, lambda cfg: export(cfg)),
    "label": (LabelConfig, lambda cfg: label(cfg)),
    "eval": (EvalConfig, lambda cfg: evaluate(cfg)),
    "plot": (PlotConfig, lambda cfg: plot_grid(cfg)),
}


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] and argv[0] in LIGHT:
        kind, command = LIGHT[argv[0]]
        cfg: Any = tyro.cli(
            kind,
            args=argv[1:],
            prog=f"gapref {argv[0]}",
            description=(kind.__doc__ or "").split("\n\n")[0],
        )
        return _dispatch(command, cfg)
    return _main(argv)


def _dispatch(command: Any, cfg: Any) -> int:
    """Run ``command(cfg)``: a bad value or checkpoint in one sentence (exit status 2), an
    interrupt as 130."""
    try:
        return int(command(cfg))
    except (ConfigError, CheckpointError) as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        print(
            "gapref: interrupted; every stored label is kept in the run's prefs.sqlite.",
            file=sys.stderr,
        )
        return 130


def _main(argv: list[str]) -> int:
    """Every command but the light ones, parsed as one tyro union of subcommands."""
    from gapref.config import TrainConfig

    try:
        defaults = _train_defaults(argv)
    except ConfigError as err:
        return _fail(str(err))
    commands: dict[str, Any] = {
        "train": TrainConfig,
        "label": LabelConfig,
        "eval": EvalConfig,
        "export": ExportConfig,
        "reproduce": ReproduceConfig,
        "plot": PlotConfig,
    }
    choices = []
    for name, kind in commands.items():
        about = (kind.__doc__ or "").split("\n\n")[0]
        if kind is TrainConfig:  # its defaults are the presets named on its command line
            marker = tyro.conf.subcommand(name, default=defaults, description=about)
        else:
            marker = tyro.conf.subcommand(name, description=about)
        choices.append(Annotated[kind, marker])
    cfg = tyro.cli(
        Union[tuple(choices)],  # type: ignore[call-overload]  # noqa: UP007
        args=argv,
        prog="gapref",
        description="Teach a simulated robot from pairwise preferences (GAN-assisted PbRL).",
    )
    if isinstance(cfg, ReproduceConfig):
        return _dispatch(reproduce_grid, cfg)
    if isinstance(cfg, TrainConfig):
        return _dispatch(lambda c: _train_or_resume(c, argv), cfg)
    for kind, command in LIGHT.values():
        if isinstance(cfg, kind):
            return _dispatch(command, cfg)
    raise AssertionError(f"no command runs {type(cfg).__name__}")


#: What ``gapref train --resume RUN`` takes beside it: how the run shows its progress. Every
#: other setting is the run's own, saved in its config.json.
RESUME_FLAGS = ("--resume", "--progress", "--no-progress")


def _train_or_resume(cfg: TrainConfig, argv: list[str]) -> int:
    from gapref.config import resume_config
    from gapref.validate import validate_train

    if cfg.resume is None:
        validate_train(cfg)
        return train(cfg)
    given = [a.split("=")[0] for a in argv[1:] if a.startswith("--")]
    others = [flag for flag in given if flag not in RESUME_FLAGS]
    if others:
        raise ConfigError(
            f"--resume continues {cfg.resume} with the settings it was started with; "
            f"{', '.join(others)} cannot change them (drop {'it' if len(others) == 1 else 'them'}, "
            f"or start a new run with --out)."
        )
    run = cfg.resume
    resumed = replace(resume_config(run), progress=cfg.progress)
    validate_train(resumed, resuming=True)
    check_not_torch_era(RunDir(run).checkpoints)
    return train(resumed, resume=True)


if __name__ == "__main__":
    sys.exit(main())
