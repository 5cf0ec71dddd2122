"""Experiment tracking through torchrl's loggers (``train.loggers``), beside (not instead of) a
run's own metrics.jsonl / eval.jsonl and the zenoh stream to the live monitor.

Rank 0 of a training logs its config as hparams (dotted keys: ``train.lr``), at every logged step
``lr``, ``loss/<term>``, ``scenes_per_s`` and ``memory_mb``, after each evaluation
``eval/<split>/<metric>`` (mAP, AR, and ``eval/<split>/AP_0.25/<class>``: MLflow allows no '@'
in a name, so every tracker gets '_' for it), and at the end the final checkpoint (MLflow:
the artifact ``checkpoints/last.pt``). `LOGGERS` is the one table of trackers:

    csv          <tracking_dir>/csv/<run>/scalars/<metric>.csv (step,value), texts/hparams0.txt
    tensorboard  <tracking_dir>/tensorboard/<run>/ (event files)
    mlflow       ``train.tracking_uri`` (default sqlite:///<run dir>/mlflow.db): experiment = the
                 config name, run = the run directory's name; a sqlite store keeps artifacts in
                 ``mlartifacts/`` beside its file
    wandb        <tracking_dir>/wandb, offline unless $WANDB_MODE says otherwise (``wandb sync``)

``tracking_dir`` is ``train.tracking_dir`` (default: the run directory). A resumed training goes
on in the same tracked run: the MLflow run id and the W&B id are kept in ``<run dir>/tracking.json``;
TensorBoard hides (``purge_step``) and the CSV files drop what an interrupted session logged after
the checkpoint it resumes from (MLflow cannot delete metric values: those steps appear twice, with
the same losses, since resume is exact).
"""

from __future__ import annotations

import importlib
import json
import math
import os
import re
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from torchrl.record.loggers import CSVLogger, Logger, MLFlowLogger, TensorboardLogger, WandbLogger

from eon.config import flatten

INSTALL = "pip install 'eon[tracking]'"
STATE_FILE = "tracking.json"
MLFLOW_MAX_PARAM_LENGTH = 6000  # MLflow refuses longer param values


@dataclass(frozen=True)
class TrackedRun:
    """One training as the trackers see it."""

    run_dir: Path
    experiment: str  # the config name: MLflow experiment, W&B group
    name: str  # the run directory's name: the tracked run's name
    tracking_uri: str  # MLflow's store
    tracking_dir: Path  # the folder of the file-based trackers
    start_step: int  # optimizer steps already done (a resumed training)


# ---------------------------------------------------------------------------------------------
# csv


def _open_csv(run: TrackedRun, stored: dict) -> tuple[Logger, dict]:
    folder = run.tracking_dir / "csv"
    for table in (folder / run.name / "scalars").rglob("*.csv"):
        rows = table.read_text().splitlines()
        table.write_text("".join(f"{row}\n" for row in rows if _csv_step(row) <= run.start_step))
    return CSVLogger(run.name, log_dir=str(folder)), {}


def _csv_step(row: str) -> float:
    try:
        return int(row.split(",", 1)[0])
    except ValueError:
        return math.inf  # a row cut by a kill


# ---------------------------------------------------------------------------------------------
# tensorboard


class ResumingTensorboardLogger(TensorboardLogger):
    """torchrl's TensorBoard logger whose writer hides what an interrupted session wrote after
    step ``purge_step - 1`` (TensorBoard's ``purge_step``; None: a fresh run)."""

    def __init__(self, exp_name: str, log_dir: str, purge_step: int | None = None):
        self.purge_step = purge_step
        super().__init__(exp_name, log_dir)

    def _create_experiment(self):
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=self.purge_step)


def _open_tensorboard(run: TrackedRun, stored: dict) -> tuple[Logger, dict]:
    purge_step = run.start_step + 1 if run.start_step else None
    return ResumingTensorboardLogger(run.name, str(run.tracking_dir / "tensorboard"), purge_step), {}


# ---------------------------------------------------------------------------------------------
# mlflow


class ResumingMLFlowLogger(MLFlowLogger):
    """torchrl's MLflow logger that continues the run ``run_id`` (a resumed training) or starts
    one named ``run_name``; its params are logged with MLflow alone (torchrl's step needs
    omegaconf), and a resumed run keeps the values it has (MLflow refuses to change a param)."""

    def __init__(self, exp_name: str, tracking_uri: str, run_name: str, run_id: str | None = None,
                 artifact_location: str | None = None):
        self.run_name, self.run_id = run_name, run_id
        super().__init__(exp_name, tracking_uri, artifact_location=artifact_location)

    def _create_experiment(self):
        import mlflow

        if self.run_id is not None:
            try:
                run = mlflow.start_run(run_id=self.run_id)
                self.id = run.info.experiment_id
                return run
            except mlflow.exceptions.MlflowException as err:
                warnings.warn(f"MLflow run {self.run_id} cannot be continued ({err}); starting a new run",
                              stacklevel=2)
        experiment = mlflow.get_experiment_by_name(self._mlflow_kwargs["name"])
        self.id = experiment.experiment_id if experiment else mlflow.create_experiment(**self._mlflow_kwargs)
        run = mlflow.start_run(experiment_id=self.id, run_name=self.run_name)
        self.run_id = run.info.run_id
        return run

    def log_hparams(self, cfg: dict) -> None:
        import mlflow

        kept = mlflow.get_run(self.run_id).data.params
        params = {k: str(v)[:MLFLOW_MAX_PARAM_LENGTH] for k, v in cfg.items()}
        changed = sorted(k for k, v in params.items() if k in kept and kept[k] != v)
        if changed:
            warnings.warn(f"MLflow run {self.run_id} keeps its params {', '.join(changed)} as first logged "
                          "(MLflow cannot change a param); the run directory's config.yaml has the new values",
                          stacklevel=2)
        mlflow.log_params({k: v for k, v in params.items() if k not in kept})


def _artifact_location(tracking_uri: str) -> str | None:
    """A sqlite store's artifacts go to ``mlartifacts/`` beside its file (MLflow's default is
    ./mlruns under the working directory); other stores (a server) choose their own."""
    if not tracking_uri.startswith("sqlite:///"):
        return None
    return (Path(tracking_uri.removeprefix("sqlite:///")).resolve().parent / "mlartifacts").as_uri()


def _open_mlflow(run: TrackedRun, stored: dict) -> tuple[Logger, dict]:
    run_id = stored.get("run_id") if stored.get("tracking_uri") == run.tracking_uri else None
    logger = ResumingMLFlowLogger(run.experiment, run.tracking_uri, run.name, run_id,
                                  _artifact_location(run.tracking_uri))
    return logger, {"tracking_uri": run.tracking_uri, "run_id": logger.run_id}


def _finish_mlflow(logger: Logger, status: str, checkpoint: Path | None) -> None:
    import mlflow

    try:
        if checkpoint is not None:
            mlflow.log_artifact(str(checkpoint), artifact_path="checkpoints")
    finally:
        mlflow.end_run(status)


# ---------------------------------------------------------------------------------------------
# wandb


def _open_wandb(run: TrackedRun, stored: dict) -> tuple[Logger, dict]:
    run_id = stored.get("id") or uuid.uuid4().hex[:12]
    logger = WandbLogger(run.name, save_dir=str(run.tracking_dir), id=run_id,  # wandb writes <save_dir>/wandb/
                         project=os.environ.get("WANDB_PROJECT", "eon"), group=run.experiment,
                         mode=os.environ.get("WANDB_MODE", "offline"))
    return logger, {"id": run_id}


# ---------------------------------------------------------------------------------------------
# the table


def _close(logger: Logger, status: str, checkpoint: Path | None) -> None:
    logger.close()


@dataclass(frozen=True)
class Backend:
    """A tracker: the module it needs (None: torchrl alone), how a training opens it (returning the
    logger and the ids to keep for a resumed session), how the training ends it."""

    package: str | None
    open: Callable[[TrackedRun, dict], tuple[Logger, dict]]
    finish: Callable[[Logger, str, Path | None], None] = _close


LOGGERS = {
    "csv": Backend(None, _open_csv),
    "tensorboard": Backend("tensorboard", _open_tensorboard),
    "mlflow": Backend("mlflow", _open_mlflow, _finish_mlflow),
    "wandb": Backend("wandb", _open_wandb),
}


def check_logger_names(names) -> None:
    """ValueError naming the known trackers when ``names`` has another."""
    unknown = [name for name in names if name not in LOGGERS]
    if unknown:
        raise ValueError(f"unknown logger(s) {', '.join(map(repr, unknown))} in train.loggers; known: "
                         f"{', '.join(LOGGERS)}")


def _require(name: str, package: str | None) -> None:
    if package is None:
        return
    try:
        importlib.import_module(package)
    except ImportError as err:
        raise ValueError(f"train.loggers: {name} needs the {package} package ({err}); install the "
                         f"tracking extra: {INSTALL}") from None


def metric_name(name: str) -> str:
    """``name`` as every tracker accepts it: characters MLflow refuses ('@', ...) become '_'."""
    return re.sub(r"[^\w.\- :/]", "_", name)


def _param(value):
    """A config value as an hparam: numbers, strings and booleans as they are, others as JSON."""
    return value if isinstance(value, (bool, int, float, str)) else json.dumps(value)


class Tracking:
    """The trackers of one training session (rank 0). A tracker that fails while training warns
    once and is dropped: it never stops the training."""

    def __init__(self, loggers: dict[str, tuple[Backend, Logger]]):
        self.loggers = loggers

    @classmethod
    def open(cls, names, run_dir, experiment: str, tracking_uri: str | None = None,
             tracking_dir: str | os.PathLike | None = None, start_step: int = 0) -> Tracking:
        """Open the trackers ``names`` (keys of `LOGGERS`) for the run in ``run_dir``; ``start_step``
        > 0: a resumed training, which continues the tracked runs kept in its tracking.json."""
        run_dir = Path(run_dir).resolve()
        state_path = run_dir / STATE_FILE
        state = json.loads(state_path.read_text()) if start_step and state_path.is_file() else {}
        run = TrackedRun(run_dir, experiment, run_dir.name, tracking_uri or f"sqlite:///{run_dir / 'mlflow.db'}",
                         Path(tracking_dir or run_dir).resolve(), start_step)
        tracking = cls({})
        try:
            for name in names:
                backend = LOGGERS[name]
                _require(name, backend.package)
                logger, state[name] = backend.open(run, state.get(name, {}))
                tracking.loggers[name] = (backend, logger)
        except BaseException:
            tracking.close("FAILED")
            raise
        state_path.write_text(json.dumps(state, indent=2))
        return tracking

    def log_hparams(self, config: dict) -> None:
        """The config, nested sections flattened to dotted keys."""
        hparams = {key: _param(value) for key, value in flatten(config).items()}
        self._each(lambda logger: logger.log_hparams(hparams))

    def log_scalars(self, scalars: dict, step: int) -> None:
        """The finite numbers of a flat ``{name: value}``, at ``step``."""
        values = {metric_name(k): float(v) for k, v in scalars.items()
                  if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}
        self._each(lambda logger: logger.log_metrics(values, step=step))

    def log_eval(self, results: dict, step: int) -> None:
        """An evaluation's ``{split: {metric: value or {class: value}}}`` as ``eval/<split>/...``."""
        self.log_scalars({f"eval/{key}": value for key, value in flatten(results, sep="/").items()}, step)

    def close(self, status: str = "FINISHED", checkpoint: Path | None = None) -> None:
        """End every tracker: ``status`` FINISHED, FAILED or KILLED (MLflow's run states);
        ``checkpoint``: the file to keep with the run (MLflow's artifact)."""
        for name, (backend, logger) in self.loggers.items():
            try:
                backend.finish(logger, status, checkpoint)
            except Exception as exc:
                warnings.warn(f"train.loggers: closing {name} failed ({type(exc).__name__}: {exc})", stacklevel=2)
        self.loggers = {}

    def _each(self, log: Callable[[Logger], None]) -> None:
        for name, (backend, logger) in list(self.loggers.items()):
            try:
                log(logger)
            except Exception as exc:
                del self.loggers[name]
                warnings.warn(f"train.loggers: {name} failed ({type(exc).__name__}: {exc}); training goes on "
                              "without it", stacklevel=3)
                try:
                    backend.finish(logger, "FAILED", None)
                except Exception:
                    pass  # already reported
