"""An experiment = one YAML file in configs/: data, model, loss, training, evaluation, telemetry.

Each section maps one-to-one onto the constructor arguments of what it builds:
``model`` and ``loss`` -> the dataclasses of the family that ``model.detector`` names (`eon.models.FAMILIES`:
`VoteNetConfig` / `VoteNetLossConfig` by default), ``train`` ->
`eon.train.TrainConfig`, ``telemetry`` -> `eon.telemetry.TelemetryConfig`, ``data`` ->
`DataConfig` below (the dataset and its transforms). `load_experiment` validates the file (an
unknown or mistyped key is an error naming it and the file) and applies ``key=value`` overrides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, make_dataclass
from pathlib import Path
from typing import Literal

import torch

from eon.config import MAX_DEPTH, ConfigError, apply_overrides, from_dict, load_yaml, quoted, to_dict
from eon.data.datasets import DATASETS, Transformed, dataset_kind
from eon.models import DEFAULT_FAMILY, FAMILIES, family_name
from eon.models.votenet.config import VoteNetConfig, VoteNetLossConfig
from eon.telemetry.config import TelemetryConfig
from eon.train.trainer import TrainConfig

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
# the largest input a config may ask for: 2^22 points (ScanNet rooms are 50k-500k, a KITTI sweep 120k)
MAX_POINTS = 2**22
MAX_OBJECTS = 4096


@dataclass
class ProceduralDataConfig:
    """Arguments of `eon.data.synthetic.indoor.ProceduralIndoor` (besides split and transform)."""

    num_train_scenes: int = 2000
    num_val_scenes: int = 200
    seed: int = 0
    orientation: Literal["layout", "uniform"] = "layout"
    occlusion: bool = True
    noise: float = 0.01
    density: float = 450.0
    room_orientation: Literal["aligned", "random"] = "aligned"  # walls on the axes (ScanNet-like) or any yaw
    room_jitter_degrees: float = 5.0  # "aligned": uniform yaw jitter of the whole room, degrees
    # "full": the whole room (ScanNet-like); "single": one Kinect-like depth frame in SUN RGB-D's
    # upright camera frame (walls at the camera's yaw), which needs occlusion and leaves noise,
    # density, room_orientation and room_jitter_degrees at their defaults (ProceduralIndoor)
    view: Literal["full", "single"] = "full"
    cache: bool = False  # keep generated scenes in memory (before resampling/augmentation)
    # also keep them in this folder, one file per split and room settings, for later runs (the
    # demo's two models share their rooms this way); None: generate in every run
    cache_dir: str | None = None

    def __post_init__(self):
        if self.num_train_scenes < 1 or self.num_val_scenes < 1:
            raise ValueError("num_train_scenes and num_val_scenes must be >= 1")
        if self.cache_dir is not None and (not isinstance(self.cache_dir, str) or not self.cache_dir.strip()):
            raise ValueError(f"cache_dir must be a folder path or null, got {self.cache_dir!r}")
        from eon.data.synthetic.indoor.dataset import check_view

        check_view(self.view, self.occlusion, self.room_orientation, self.room_jitter_degrees, self.noise,
                   self.density)


@dataclass
class StreetDataConfig:
    """Arguments of `eon.data.synthetic.street.ProceduralStreet` (besides split and transform)."""

    num_train_scenes: int = 2000
    num_val_scenes: int = 200
    seed: int = 0
    fov_deg: float | None = 45.0
    noise: float = 0.02
    dropout: float = 0.05

    def __post_init__(self):
        if self.num_train_scenes < 1 or self.num_val_scenes < 1:
            raise ValueError("num_train_scenes and num_val_scenes must be >= 1")


@dataclass
class CustomDataConfig:
    """Your own data: what `eon prepare custom` wrote to ``<data.root>/dataset.json`` (eon.data.readers.custom).

    Left empty (``classes: []``, as in the shipped custom_* configs), it is read from that file
    when the experiment is loaded, and ``model.num_classes`` is set to the number of classes; the
    filled-in values are stored with every checkpoint, so `eon predict` needs no data folder.
    classes: names in label order. mean_sizes: [C,3] mean box (length, width, height) in metres.
    up_axis, units, bin_features: how the point-cloud files are read (the cache is z up, metres;
    `eon predict` converts its inputs into that frame and its results back the same way).
    """

    classes: tuple[str, ...] = ()
    mean_sizes: tuple[tuple[float, float, float], ...] = ()
    up_axis: Literal["z", "y"] = "z"
    units: Literal["m", "cm", "mm"] = "m"
    bin_features: int = 1  # feature columns after x, y, z in a .bin file

    def __post_init__(self):
        if len(self.mean_sizes) != len(self.classes):
            raise ValueError(f"data.custom: {len(self.classes)} classes but {len(self.mean_sizes)} mean sizes")
        if any(not (math.isfinite(v) and v > 0) for row in self.mean_sizes for v in row):
            raise ValueError(f"data.custom.mean_sizes must be finite and > 0, got {self.mean_sizes}")
        if self.bin_features < 0:
            raise ValueError(f"data.custom.bin_features must be >= 0, got {self.bin_features}")


@dataclass
class AugmentConfig:
    """Training-time transforms (VoteNet's, plus the paper's ObjAug). Angles in degrees."""

    flip: bool = True  # mirror x (YZ plane) with p = 0.5
    flip_y: bool = False  # also mirror y (XZ plane) with p = 0.5, independently (VoteNet's ScanNet)
    rotate_degrees: float = 5.0
    scale: tuple[float, float] | None = None
    object_rotation_degrees: float = 0.0  # ObjAug: rotate each object about its own axis; 0 = off

    def __post_init__(self):
        if self.rotate_degrees < 0 or self.object_rotation_degrees < 0:
            raise ValueError("rotation ranges must be >= 0 degrees")
        if self.scale is not None and not 0 < self.scale[0] <= self.scale[1]:
            raise ValueError(f"scale must be (low, high) with 0 < low <= high, got {self.scale}")


@dataclass
class DataConfig:
    """Which dataset, how scenes are resampled, and the training augmentation.

    dataset: ``procedural`` (embedded default), ``scannet_scan2cad`` (``root`` = the folder written
    by ``eon prepare scannet``), ``sunrgbd`` (``root`` = VoteNet's preprocessed folder),
    ``scannet18`` (``root`` = an mmdet3d info .pkl; axis-aligned boxes), ``custom`` (your own
    data: ``root`` = the folder written by ``eon prepare custom``; see `CustomDataConfig`).
    eval_splits: procedural ``val`` and/or ``unusual`` (orientations unusual for the layout).
    """

    dataset: str = "procedural"  # a key of eon.data.datasets.DATASETS
    root: str | None = None
    num_points: int = 40000
    # None: a uniform draw of num_points; f in [0, 1]: at most f * num_points of the points near the
    # ground, the rest from the others (eon.data.transforms.ResamplePoints; for LiDAR scans)
    ground_share: float | None = None
    max_objects: int = 64
    use_color: bool = False
    procedural: ProceduralDataConfig = field(default_factory=ProceduralDataConfig)
    street: StreetDataConfig = field(default_factory=StreetDataConfig)
    custom: CustomDataConfig = field(default_factory=CustomDataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    eval_splits: tuple[str, ...] = ("val",)

    def __post_init__(self):
        if self.num_points < 1 or self.max_objects < 1:
            raise ValueError("num_points and max_objects must be >= 1")
        if self.num_points > MAX_POINTS or self.max_objects > MAX_OBJECTS:
            raise ValueError(f"num_points must be <= {MAX_POINTS:,} and max_objects <= {MAX_OBJECTS:,} (got "
                             f"{self.num_points:,}, {self.max_objects:,}): a detector's input is a sample of the scene")
        if self.ground_share is not None and (isinstance(self.ground_share, bool) or not 0 <= self.ground_share <= 1):
            raise ValueError(f"ground_share must be a fraction in [0, 1] or null, got {self.ground_share!r}")
        kind = dataset_kind(self.dataset)
        if kind.needs_root and not self.root:
            raise ValueError(f"dataset {self.dataset!r} needs data.root (the dataset folder or file)")
        allowed = kind.eval_splits
        for split in self.eval_splits:
            if split not in allowed:
                raise ValueError(f"eval split {split!r} is not one of {allowed} for dataset {self.dataset!r}")

    @property
    def feature_channels(self) -> int:
        """Input feature width after the transforms: height (+ RGB when use_color); outdoor: intensity."""
        if DATASETS[self.dataset].outdoor:
            return 1
        return 1 + (3 if self.use_color else 0)


@dataclass
class EvalConfig:
    batch_size: int = 4
    iou_thresholds: tuple[float, ...] = (0.25, 0.5)
    every_epochs: int = 0  # evaluate during training every this many epochs (0: only by `eon eval`)

    def __post_init__(self):
        if self.batch_size < 1 or not self.iou_thresholds or not all(0 < t < 1 for t in self.iou_thresholds):
            raise ValueError("eval batch_size must be >= 1 and IoU thresholds in (0, 1)")


@dataclass
class ExperimentConfig:
    name: str = "experiment"
    description: str = ""
    data: DataConfig = field(default_factory=DataConfig)
    model: VoteNetConfig = field(default_factory=VoteNetConfig)
    loss: VoteNetLossConfig = field(default_factory=VoteNetLossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    telemetry: TelemetryConfig = field(default_factory=lambda: TelemetryConfig(enabled=False))

    def __post_init__(self):
        if self.data.dataset == "custom":
            _resolve_custom(self)
        if self.model.input_features != self.data.feature_channels:
            raise ValueError(
                f"model.input_features={self.model.input_features} but the data gives "
                f"{self.data.feature_channels} feature channel(s) (height{' + RGB' if self.data.use_color else ''})"
            )


def _resolve_custom(config: ExperimentConfig) -> None:
    """Fill ``data.custom`` from ``<data.root>/dataset.json`` (when empty and the file exists)
    and set ``model.num_classes`` to its number of classes; options the config sets must agree
    with how the folder was prepared."""
    from eon.data.readers.custom import INFO_FILE, read_dataset_info

    custom = config.data.custom
    if custom.classes:
        if config.model.num_classes != len(custom.classes):
            raise ValueError(f"model.num_classes={config.model.num_classes} but data.custom.classes has "
                             f"{len(custom.classes)} classes")
        return
    if not (Path(config.data.root) / INFO_FILE).is_file():
        return  # not prepared yet: class_names / build_dataset say so when they are needed
    info = read_dataset_info(config.data.root)
    for name, flag in (("up_axis", "--up-axis"), ("units", "--units"), ("bin_features", "--features")):
        given = getattr(custom, name)
        if given != getattr(CustomDataConfig, name) and given != info[name]:
            raise ValueError(f"data.custom.{name}={given!r} but {config.data.root} was prepared with {info[name]!r} "
                             f"(prepare it again with {flag} {given}, or drop the setting)")
    config.data.custom = CustomDataConfig(
        classes=tuple(info["classes"]), mean_sizes=tuple(tuple(float(v) for v in row) for row in info["mean_sizes"]),
        up_axis=info["up_axis"], units=info["units"], bin_features=int(info["bin_features"]),
    )
    config.model.num_classes = len(info["classes"])


def resolve_config_path(name_or_path: str | Path) -> Path:
    """A config file path, or the name of a shipped config (``eon configs`` lists them)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    for candidate in (CONFIG_DIR / name_or_path, CONFIG_DIR / f"{name_or_path}.yaml"):
        if candidate.is_file():
            return candidate
    raise ConfigError(f"{name_or_path}: config file not found (nor a shipped config of that name; see `eon configs`)")


def load_experiment(name_or_path: str | Path, overrides: list[str] = ()) -> ExperimentConfig:
    """Load, merge onto its ``base`` (if any), apply overrides, validate."""
    path = resolve_config_path(name_or_path)
    tree = load_config_tree(path)
    data = apply_overrides(tree, list(overrides))
    try:
        return from_dict(experiment_class(data), data, source=str(path))
    except ConfigError as err:
        if overrides:  # a bad value or key that only an override brought in is the command line's
            try:
                from_dict(experiment_class(tree), tree, source=str(path))
            except ConfigError:
                raise err from None
            given = " ".join(overrides)
            raise ConfigError(str(err).replace(str(path), f"command-line override ({given}) on {path.name}", 1)) from None
        raise


def load_config_tree(path: Path, seen: tuple = ()) -> dict:
    """A config file as a mapping. ``base: NAME`` names another config (a shipped name or a path
    relative to this file) whose values this file's values override, section by section."""
    data = load_yaml(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: 'base' must be the name of another config, got {base!r}")
    relative = path.parent / base
    try:
        base_path = relative if relative.is_file() else resolve_config_path(base)
    except ConfigError:
        raise ConfigError(f"{path}: base {quoted(base)} not found (neither {relative} nor a shipped config; "
                          "see `eon configs`)") from None
    if base_path.resolve() in seen:
        raise ConfigError(f"{path}: 'base' chain loops back to {base_path}")
    if len(seen) >= MAX_DEPTH:
        raise ConfigError(f"{path}: 'base' chain more than {MAX_DEPTH} files deep")
    return _merge(load_config_tree(base_path, seen + (path.resolve(),)), data)


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


# the experiment dataclass of each detector family: ExperimentConfig with that family's model and loss
def _experiment_dataclass(family) -> type:
    cls = make_dataclass(f"{family.config.__name__.removesuffix('Config')}ExperimentConfig",
                         [("model", family.config, field(default_factory=family.config)),
                          ("loss", family.loss_config, field(default_factory=family.loss_config))],
                         bases=(ExperimentConfig,))
    cls.__module__ = __name__
    return cls


EXPERIMENT_CLASSES = {name: ExperimentConfig if name == DEFAULT_FAMILY else _experiment_dataclass(family)
                      for name, family in FAMILIES.items()}


def experiment_class(data: dict, source: str = "<config>") -> type:
    """The experiment dataclass for a raw config mapping: ``model.detector`` picks the model family
    (an unknown detector is an error listing the known ones)."""
    model = data.get("model")
    detector = model.get("detector") if isinstance(model, dict) else None
    if detector is None:
        return EXPERIMENT_CLASSES[DEFAULT_FAMILY]
    try:
        return EXPERIMENT_CLASSES[family_name(detector)]
    except ValueError as error:
        raise ConfigError(f"{source}: {error}") from None


def experiment_from_dict(data: dict, source: str = "<config>") -> ExperimentConfig:
    return from_dict(experiment_class(data, source), data, source=source)


def shipped_configs() -> list[Path]:
    return sorted(CONFIG_DIR.glob("*.yaml"))


# ---------------------------------------------------------------------------------------------
# datasets


def class_names(data: DataConfig) -> tuple[str, ...]:
    return DATASETS[data.dataset].classes(data)


def scene_transform(data: DataConfig, train: bool):
    """The per-scene transform: resample to ``num_points``, (augment when training), height feature.

    Random steps draw from torch's global generator, which `SeededScenes` seeds per (seed, epoch,
    scene index): the same scene gets the same draw whatever order or process loads it (so a
    resumed run, an evaluation and a DDP rank all see identical scenes).
    """
    from eon.data import transforms as T

    steps = [T.ResamplePoints(data.num_points, ground_share=data.ground_share)]
    if DATASETS[data.dataset].outdoor:  # keep the intensity feature, no height feature
        if train and data.augment.flip:  # lidar x is forward: mirror left/right (y -> -y)
            steps.append(T.RandomFlip(axis="y"))
        if train and data.augment.rotate_degrees > 0:
            steps.append(T.RandomYawRotation(math.radians(data.augment.rotate_degrees)))
        if train and data.augment.scale is not None:
            steps.append(T.RandomScale(*data.augment.scale))
        return T.Compose(steps)
    if train:
        aug = data.augment
        if aug.object_rotation_degrees > 0:
            steps.append(T.ObjectRotationAugmentation(math.radians(aug.object_rotation_degrees)))
        if aug.flip:
            steps.append(T.RandomFlip())
        if aug.flip_y:
            steps.append(T.RandomFlip(axis="y"))
        if aug.rotate_degrees > 0:
            steps.append(T.RandomYawRotation(math.radians(aug.rotate_degrees)))
        if aug.scale is not None:
            steps.append(T.RandomScale(*aug.scale))
    if not data.use_color:
        steps.append(T.DropFeatures())
    steps.append(T.HeightFeature())
    return T.Compose(steps)


def build_dataset(data: DataConfig, split: str, train: bool):
    """The dataset of ``split`` with its transform (training augmentation when ``train``).

    Wrap it in `eon.train.trainer.SeededScenes` (the trainer does) for reproducible draws."""
    return Transformed(DATASETS[data.dataset].scenes(data, split), scene_transform(data, train))


def mean_sizes(data: DataConfig) -> torch.Tensor:
    """[C,3] mean box sizes of the dataset's classes (the size clusters of the box coder)."""
    sizes = DATASETS[data.dataset].mean_sizes
    if sizes is not None:
        return sizes(data)
    return estimate_mean_sizes(build_dataset(data, "train", train=False), len(class_names(data)))


def estimate_mean_sizes(dataset, num_classes: int, max_scenes: int = 500) -> torch.Tensor:
    """[C,3] mean gt box size per class over (up to ``max_scenes``) scenes; 1 m where a class is absent."""
    total = torch.zeros(num_classes, 3)
    count = torch.zeros(num_classes)
    for i in range(min(len(dataset), max_scenes)):
        gt = dataset[i]["gt"]
        total.index_add_(0, gt["labels"], gt["boxes"][:, 3:6].float())
        count.index_add_(0, gt["labels"], torch.ones(len(gt["labels"])))
    return torch.where(count[:, None] > 0, total / count.clamp_min(1)[:, None], torch.ones(num_classes, 3))


def build_model(config: ExperimentConfig):
    """(detector graph, loss module) for the experiment, by its family's builders (`eon.models.FAMILIES`)."""
    names = class_names(config.data)
    if config.model.num_classes != len(names):
        raise ConfigError(
            f"model.num_classes={config.model.num_classes} but dataset {config.data.dataset!r} has {len(names)} classes"
        )
    family = FAMILIES[family_name(config.model.detector)]
    detector = family.build(config.model, mean_sizes(config.data))
    return detector, family.build_loss(config.model, config.loss, detector)


def config_dict(config: ExperimentConfig) -> dict:
    return to_dict(config)
