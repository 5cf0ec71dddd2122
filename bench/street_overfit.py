"""Can a street detector overfit a few streets? The outdoor learning-health probe, per class.

    python bench/street_overfit.py street_pointrcnn [--streets 4] [--steps 300] [--every 100] [overrides...]

Trains the config's model and optimiser on ``--streets`` training streets (no augmentation,
constant LR, batch = the streets, `tests/detectors/overfit.py`'s protocol for rooms) and every
``--every`` steps prints, per class on those same streets, `bench.street_diagnosis`'s stage by
stage table (points, foreground probability, candidates, stage-one box, RoI, detection) and the
KITTI 3D AP40 (moderate) of the refined detections and of the RoIs. A healthy detector reaches a
high AP on the streets it trains on for every class; where it does not, the table says which
stage stops it. Prints; writes nothing outside a temporary run folder (``--out`` keeps it).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.street_diagnosis import diagnose, format_table, stage_one_ap  # noqa: E402
from eon.experiment import build_dataset, build_model, load_experiment  # noqa: E402
from eon.pipeline import evaluate, make_collate  # noqa: E402
from eon.train.trainer import SeededScenes, Trainer, seed_everything  # noqa: E402


def overfit_street_config(name: str, streets: int, steps: int, overrides=()):
    """``name``'s config set up to overfit ``streets`` training streets for ``steps`` steps."""
    return load_experiment(name, [
        f"data.street.num_train_scenes={streets}", "data.street.num_val_scenes=1",
        "data.augment.flip=false", "data.augment.rotate_degrees=0", f"train.batch_size={streets}",
        f"train.epochs={steps}", "train.lr_decay_epochs=[]", "train.bn_momentum_step=100000",
        "train.log_every=100000", "train.device=cpu", *overrides,
    ])


def report(step: int, seconds: float, detector, streets, config) -> str:
    table = diagnose(detector, streets, config)
    refined, first = evaluate(detector, streets, config), stage_one_ap(detector, streets, config)
    return f"step {step} ({seconds:.0f} s)\n" + format_table(table, refined, first)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--streets", type=int, default=4)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--every", type=int, default=100)
    parser.add_argument("--out", type=Path, help="keep the run folder (checkpoints) here; default: a temporary one")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_intermixed_args(argv)
    config = overfit_street_config(args.config, args.streets, args.steps, args.overrides)
    seed_everything(config.train.seed)
    detector, loss = build_model(config)
    streets = SeededScenes(build_dataset(config.data, "train", train=False), config.train.seed, 0)
    start = time.perf_counter()

    def eval_fn(model, epoch):
        print(report(epoch + 1, time.perf_counter() - start, model, streets, config), flush=True)
        return {}

    with tempfile.TemporaryDirectory() as scratch:
        run_dir = args.out or scratch
        Trainer(detector, loss, build_dataset(config.data, "train", train=True), make_collate(config.data.max_objects),
                config.train, run_dir, eval_fn=eval_fn, eval_every_epochs=args.every).fit()
    return 0


if __name__ == "__main__":
    sys.exit(main())
