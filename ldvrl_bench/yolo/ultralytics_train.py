"""Ultralytics YOLO11n / YOLOv8n trained on OUR detection dataset, offline, exported to ONNX for the runtime.

``ldvrl-bench train-detector --arch yolo11n|yolov8n``: whether the paper's YOLOv4-tiny is still the right choice
against today's nano detectors is measured, not assumed: the Ultralytics nano models are trained on the same
simulator frames with the same split and scored by the same ``eval-detector`` (pycocotools).

* **Its own venv** (README "Ultralytics detectors"): Ultralytics imports torchvision unconditionally and no CPU
  torchvision exists beside the project's torch 2.13.0 CPU build, so the extra pins torch 2.14.1 + torchvision
  0.29.1 (CUDA builds that run on the CPU). Nothing else in the toolkit needs Ultralytics; this module imports it
  lazily (``import_ultralytics``), so the main venv can read the run folders and ship their ONNX.
* **Offline**: the model is built from its yaml (``YOLO("yolo11n.yaml")``, random init, nothing downloaded);
  ``YOLO_OFFLINE=1`` (Ultralytics' online check answers False without a DNS lookup), ``YOLO_AUTOINSTALL=0`` (no
  pip from inside a run), Ultralytics' settings dir in THE cache (``<cache>/ultralytics``, not ``~/.config``),
  ``plots=False``, matplotlib's DejaVu Sans as Ultralytics' "Arial.ttf" (its dataset check fetches that font
  even offline and unplotted: ``_local_fonts``), ``amp=False`` (the AMP check downloads a model on GPUs), ONNX
  export with ``simplify=False`` (onnxslim is not installed). ``tests/yolo/test_ultralytics_train.py`` trains with every
  non-loopback connection refused and checks none was attempted.
* **Same data, same split**: ``RUN/dataset/`` mirrors the dataset's ``<input>/images|labels/<split>/`` with one
  symlink per file, and ``RUN/dataset.yaml`` points Ultralytics at it (train / val / test = our world-disjoint
  splits; class names from the manifest). Ultralytics writes its label caches (``labels/<split>.cache``) into the
  mirror, never into the dataset folder.
* **Letterbox**: training at ``imgsz=128`` keeps the 128x72 frames unscaled (the long side is 128) inside mosaics;
  validation runs rectangular batches (``rect=True``), i.e. 128x96 with Ultralytics' centred 114-grey padding,
  which is what ``OnnxUltralyticsDetector`` feeds at run time (its module docstring).
* **Recipe**: Ultralytics' defaults (mosaic, HSV, flips, ``close_mosaic=10``, its loss and assigner) except the
  optimiser spelled out: AdamW at ``lr`` (0.002, what Ultralytics' ``optimizer=auto`` picks for 1 class under
  10 k iterations) and the seed (``deterministic=True``). One torch thread unless told otherwise.

Run folder: ``config.json`` (this module's config), ``dataset.yaml``, ``dataset/`` (symlinks), ``ultralytics/``
(Ultralytics' own: ``results.csv``, ``args.yaml``, ``weights/{best,last}.pt``), ``model.onnx`` + sidecar
(``"trained": true``, the dataset manifest's sha256), ``summary.json`` (``result_record``).
About pickles: Ultralytics' checkpoints are pickles that Ultralytics itself writes and reads back (its resume,
its final validation, the export from ``best.pt``); this module never unpickles anything, and ``--resume`` only
hands Ultralytics a ``last.pt`` that this same command wrote in RUN.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ldvrl_bench.data.detect import SPLITS
from ldvrl_bench.yolo import coco_eval
from ldvrl_bench.yolo.data import read_manifest
from ldvrl_bench.yolo.ship import to_fp16_storage
from ldvrl_bench.yolo.train import dataset_sha256
from ldvrl_runtime import paths
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.detectors.model_files import read_sidecar, sha256_file, sidecar_path, update_dir_manifest
from ldvrl_runtime.detectors.onnx_ultralytics import META_ARCH, META_DATASET_SHA, META_TRAINED, OnnxUltralyticsDetector
from ldvrl_runtime.detectors.registry import ULTRALYTICS_ARCHS
from ldvrl_runtime.fileio import write_bytes_atomic, write_json_atomic, write_text_atomic
from ldvrl_runtime.provenance import result_record

#: The pinned release the extra installs (``pyproject.toml``'s ``ultralytics`` extra).
ULTRALYTICS_VERSION = "8.4.190"
#: How to get Ultralytics (README "Ultralytics detectors"): a venv of its own, beside the main one.
INSTALL_COMMAND = ("python -m venv ~/venv-ultra && ~/venv-ultra/bin/pip install 'ldvrl-bench[sim,ultralytics]' "
                   "(README: Ultralytics detectors)")
#: Ultralytics' run folder inside ours.
ULTRA_DIR = "ultralytics"


@dataclass(frozen=True)
class UltralyticsTrainConfig:
    """One ``train-detector --arch yolo11n|yolov8n`` run.

    Attributes:
        data: the detection dataset folder (``ldvrl-bench dataset detect --out``).
        arch: ``yolo11n`` or ``yolov8n`` (built from Ultralytics' bundled yaml; random init).
        input_kind: ``rgb`` (Ultralytics reads 8-bit 3-channel images; depth is the darknet path's).
        epochs: passes over the train split.
        batch: images per optimiser step.
        imgsz: Ultralytics' ``imgsz`` (long side; 128 keeps our 128x72 frames unscaled).
        lr: AdamW's initial learning rate (Ultralytics' ``lr0``).
        seed: Ultralytics' ``seed`` (with ``deterministic=True``).
        threads: torch threads.
        train_limit: use only the first N train frames (by file name; None = all).
    """

    data: str
    arch: str = "yolo11n"
    input_kind: str = "rgb"
    epochs: int = 15
    batch: int = 32
    imgsz: int = 128
    lr: float = 2e-3
    seed: int = 0
    threads: int = 1
    train_limit: int | None = None

    def __post_init__(self) -> None:
        if self.arch not in ULTRALYTICS_ARCHS:
            raise ValueError(f"--arch {self.arch!r}: the Ultralytics path trains {' or '.join(ULTRALYTICS_ARCHS)}")
        if self.input_kind != "rgb":
            raise ValueError(f"--input {self.input_kind!r}: the Ultralytics path trains on rgb frames only (a depth "
                             f"detector: --arch yolov4-tiny --input depth)")
        if self.imgsz < 32 or self.imgsz % 32:
            raise ValueError(f"imgsz must be a multiple of 32 (>= 32), got {self.imgsz}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> UltralyticsTrainConfig:
        return config_from_dict(cls, d)


def offline_environment() -> dict[str, str]:
    """Set (and return) the environment that keeps Ultralytics offline and out of ``~/.config``.

    Must run before ``ultralytics`` is first imported: it reads these at import time.
    """
    settings_dir = paths.cache_dir() / "ultralytics"
    settings_dir.mkdir(parents=True, exist_ok=True)
    env = {"YOLO_OFFLINE": "1", "YOLO_AUTOINSTALL": "0", "YOLO_CONFIG_DIR": str(settings_dir)}
    os.environ.update(env)
    return env


def import_ultralytics() -> Any:
    """The ``ultralytics`` module, imported offline, with its settings that could phone home turned off.

    Raises:
        RuntimeError: Ultralytics (or its torchvision) is not installed here; one line naming the extra.
    """
    offline_environment()
    try:
        import ultralytics
        from ultralytics import settings
    except ImportError as e:
        raise RuntimeError(f"--arch yolo11n / yolov8n needs the ultralytics extra ({e.name or e} is not importable "
                           f"here), in a venv of its own: {INSTALL_COMMAND}") from None
    home = Path(os.environ["YOLO_CONFIG_DIR"])
    # no analytics, no logger integrations; its relative weights/ and runs/ would land in the cwd (a checkout's
    # weights/ folder, say): THE cache instead
    changes: dict[str, Any] = {k: False for k in ("sync", "wandb", "mlflow", "comet", "clearml", "dvc", "neptune",
                                                  "raytune", "tensorboard", "hub") if k in settings}
    changes.update(weights_dir=str(home / "weights"), runs_dir=str(home / "runs"), datasets_dir=str(home / "datasets"))
    settings.update(changes)
    _local_fonts()
    return ultralytics


def _local_fonts() -> None:
    """Ultralytics' dataset check asks for Arial.ttf whatever ``plots`` says, and fetches it from GitHub when it is
    not in its config dir (an HTTP HEAD even with ``YOLO_OFFLINE``): give it matplotlib's DejaVu Sans (a
    dependency of Ultralytics, so always there) under those names. Plots are off, so no glyph is ever drawn."""
    import shutil

    from matplotlib import get_data_path
    from ultralytics.utils import USER_CONFIG_DIR

    font = Path(get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        dst = Path(USER_CONFIG_DIR) / name
        if not dst.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(font, dst)


def dataset_split_files(data: Path, kind: str, split: str) -> list[Path]:
    """The images of one split, sorted by name (the contract's ``<kind>/images/<split>/NNNNNN.png``).

    Raises:
        ValueError: the folder is missing or empty, or an image has no label file.
    """
    img_dir = data / kind / "images" / split
    images = sorted(img_dir.glob("*.png")) if img_dir.is_dir() else []
    if not images:
        raise ValueError(f"{data} is not a usable detection dataset: {img_dir} has no PNG images")
    for p in images:
        if not (data / kind / "labels" / split / f"{p.stem}.txt").is_file():
            raise ValueError(f"{data}: image {p.name} of split {split} has no label {kind}/labels/{split}/{p.stem}.txt")
    return images


def write_dataset_mirror(cfg: UltralyticsTrainConfig, run: Path) -> Path:
    """``RUN/dataset/{images,labels}/<split>/`` as symlinks to the dataset's files, and ``RUN/dataset.yaml``.

    The yaml is generated from the manifest (class names, the splits); the counts are checked against its
    ``n_images`` so that a half-copied dataset is caught here, not as a silently smaller training set.

    Returns:
        The yaml's path.

    Raises:
        ValueError: bad dataset (see ``read_manifest``, ``dataset_split_files``), counts that disagree.
    """
    data = Path(cfg.data).expanduser().resolve()
    manifest = read_manifest(data)
    if cfg.input_kind not in manifest.get("inputs", []):
        raise ValueError(f"{data} has no {cfg.input_kind} images (it has {manifest.get('inputs')})")
    mirror = run / "dataset"
    for split in SPLITS:
        files = dataset_split_files(data, cfg.input_kind, split)
        want = manifest.get("n_images", {}).get(split)
        if want is not None and int(want) != len(files):
            raise ValueError(f"{data}: split {split} has {len(files)} images, its manifest says {want}")
        if split == "train" and cfg.train_limit is not None:
            files = files[:cfg.train_limit]
        for sub in ("images", "labels"):
            (mirror / sub / split).mkdir(parents=True, exist_ok=True)
        for img in files:
            label = data / cfg.input_kind / "labels" / split / f"{img.stem}.txt"
            for src, dst in ((img, mirror / "images" / split / img.name),
                             (label, mirror / "labels" / split / label.name)):
                if not dst.is_symlink():
                    dst.symlink_to(src)
    names = "\n".join(f"  {i}: {json.dumps(str(n))}" for i, n in enumerate(manifest["classes"]))
    text = (f"# generated by ldvrl-bench train-detector --arch {cfg.arch} from {data}/manifest.json\n"
            f"path: {json.dumps(str(mirror.resolve()))}\ntrain: images/train\nval: images/val\ntest: images/test\n"
            f"names:\n{names}\n")
    yaml_path = run / "dataset.yaml"
    write_text_atomic(yaml_path, text)
    return yaml_path


def check_run_folder(out: Path, resume: bool) -> None:
    """Refuse to overwrite a run, and refuse to resume what is not an Ultralytics run of this command."""
    if resume:
        if not (out / "config.json").is_file() or not (out / ULTRA_DIR / "weights" / "last.pt").is_file():
            raise ValueError(f"--resume {out}: not an Ultralytics detector run (no config.json and "
                             f"{ULTRA_DIR}/weights/last.pt); start one without --resume")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out} already exists; pass --resume to continue that run, or choose a new folder")


def train_args(cfg: UltralyticsTrainConfig, yaml_path: Path, run: Path) -> dict[str, Any]:
    """The keyword arguments of Ultralytics' ``model.train`` for ``cfg`` (everything offline and seeded)."""
    return {"data": str(yaml_path), "epochs": cfg.epochs, "batch": cfg.batch, "imgsz": cfg.imgsz, "device": "cpu",
            "workers": 0, "seed": cfg.seed, "deterministic": True, "optimizer": "AdamW", "lr0": cfg.lr,
            "amp": False, "plots": False, "pretrained": False, "project": str(run.resolve()), "name": ULTRA_DIR,
            "exist_ok": True, "verbose": False, "val": True}


def read_results_csv(path: Path) -> list[dict[str, float]]:
    """Ultralytics' ``results.csv``, one dict per epoch (keys stripped of padding, values as floats)."""
    if not path.is_file():
        return []
    with path.open(newline="", encoding="utf-8") as f:
        return [{k.strip(): float(v) for k, v in row.items() if k and v not in (None, "")}
                for row in csv.DictReader(f)]


#: An absolute POSIX path in a metadata text (Ultralytics' ``description``: "... trained on /abs/run/dataset.yaml").
_ABSOLUTE_PATH = re.compile(r"(?<![\w.~$/-])/[^\s'\",]+")


def portable_metadata(proto: Any) -> Any:
    """Rewrite the absolute paths in an ONNX model's ``description`` metadata (Ultralytics' exporter writes the
    run's dataset.yaml there) as ``paths.portable_path`` names them: a shipped file names no folder of the
    machine that made it. Returns ``proto`` (changed in place)."""
    for entry in proto.metadata_props:
        if entry.key == "description":
            entry.value = _ABSOLUTE_PATH.sub(lambda m: paths.portable_path(m.group(0)), entry.value)
    return proto


def export_onnx(ultra: Any, weights: Path, out: Path, cfg: UltralyticsTrainConfig, dataset_sha: str) -> Path:
    """Export ``weights`` (Ultralytics' ``best.pt``) to ``out``: dynamic batch and size, opset Ultralytics' best,
    not simplified; our metadata added (``ldvrl.arch``, ``ldvrl.trained``, the dataset manifest's sha256)."""
    import onnx

    model = ultra.YOLO(str(weights))
    made = Path(model.export(format="onnx", imgsz=cfg.imgsz, dynamic=True, simplify=False, device="cpu",
                             half=False, verbose=False))
    proto = portable_metadata(onnx.load(str(made)))
    for key, value in ((META_ARCH, cfg.arch), (META_TRAINED, "true"), (META_DATASET_SHA, dataset_sha)):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value

    write_bytes_atomic(out, proto.SerializeToString())
    made.unlink()
    return out


def write_sidecar(path: Path, fields: dict[str, Any]) -> Path:
    """``<path>.manifest.json``: the file's name, kind, sha256 and size, then ``fields`` (the registry reads it)."""
    record = {"file": path.name, "kind": "onnx", "sha256": sha256_file(path), "bytes": path.stat().st_size, **fields}
    write_json_atomic(sidecar_path(path), record)
    return sidecar_path(path)


def model_stats(ultra: Any, weights: Path, imgsz: tuple[int, int]) -> dict[str, Any]:
    """Parameters and GFLOPs (Ultralytics' thop count, one multiply-add = 2 FLOPs) at ``imgsz`` (h, w)."""
    from ultralytics.utils.torch_utils import get_flops, get_num_params

    net = ultra.YOLO(str(weights)).model
    return {"params": int(get_num_params(net)), "gflops": {f"{imgsz[1]}x{imgsz[0]}": float(get_flops(net, imgsz))}}


def train_ultralytics(cfg: UltralyticsTrainConfig, out: str | os.PathLike[str], *,
                      resume: bool = False) -> dict[str, Any]:
    """Train (or resume) an Ultralytics run on our dataset, export ONNX, write the summary; returns its results.

    Raises:
        RuntimeError: Ultralytics is not installed here.
        ValueError: bad dataset, an existing run without ``resume``, a folder that is no run with it.
    """
    import torch


    run = Path(out).expanduser()
    check_run_folder(run, resume)
    ultra = import_ultralytics()
    if resume:
        cfg = UltralyticsTrainConfig.from_dict(json.loads((run / "config.json").read_text(encoding="utf-8")))
    yaml_path = write_dataset_mirror(cfg, run) if not resume else run / "dataset.yaml"
    if not resume:
        write_json_atomic(run / "config.json", dataclasses.asdict(cfg))
    torch.set_num_threads(cfg.threads)
    import ultralytics.utils.torch_utils as tu

    tu.NUM_THREADS = cfg.threads  # select_device resets torch's threads to this on a CPU run
    t0 = time.perf_counter()
    if resume:
        ultra.YOLO(str(run / ULTRA_DIR / "weights" / "last.pt")).train(resume=True)
    else:
        ultra.YOLO(f"{cfg.arch}.yaml").train(**train_args(cfg, yaml_path, run))
    seconds = time.perf_counter() - t0
    best = run / ULTRA_DIR / "weights" / "best.pt"
    ds_sha = dataset_sha256(cfg.data)
    onnx_path = export_onnx(ultra, best, run / "model.onnx", cfg, ds_sha)
    rows = read_results_csv(run / ULTRA_DIR / "results.csv")
    stats = model_stats(ultra, best, (96, 128))
    fields = {"trained": True, "arch": cfg.arch, "dataset": paths.portable_path(cfg.data),
              "dataset_manifest_sha256": ds_sha, "input_kind": cfg.input_kind, "source_run": paths.portable_path(run),
              "ultralytics_version": ultra.__version__,
              "param_count": stats["params"]}
    write_sidecar(onnx_path, fields)
    results = {"arch": cfg.arch, "epochs": len(rows), "train_seconds": seconds,
               "train_seconds_ultralytics": rows[-1].get("time") if rows else None,
               "final": rows[-1] if rows else None, "dataset_manifest_sha256": ds_sha, "onnx": str(onnx_path),
               "ultralytics_version": ultra.__version__, "torch_version": torch.__version__, **stats}
    write_json_atomic(run / "summary.json", result_record("detector-train", results, config=dataclasses.asdict(cfg),
                                                          seed=cfg.seed))
    return results


def evaluate_ultralytics_onnx(path: str | os.PathLike[str], data: str | os.PathLike[str], split: str = "test",
                              size: tuple[int, int] = (128, 96)) -> dict[str, Any]:
    """THE test mAP of an Ultralytics ONNX file (``ldvrl_bench.yolo.coco_eval``, what ``eval-detector`` reports)
    on ``split`` of ``data``, through ``OnnxUltralyticsDetector`` (ORT, one thread, score threshold 0.001)."""
    ds = coco_eval.load_split(Path(data), split, "rgb")
    det = OnnxUltralyticsDetector(path, size=size, conf_threshold=0.001, intra_op_threads=1)
    m = coco_eval.evaluate_detector(det, ds)
    return {"map50": m["map50"], "map50_95": m["map50_95"], "split": split, "input_kind": "rgb",
            "n_images": m["n_images"], "size": f"{size[0]}x{size[1]}", "file": paths.portable_path(path),
            "evaluator": "ldvrl_bench.yolo.coco_eval (pycocotools)"}


def ship_ultralytics(run: str | os.PathLike[str], name: str, weights_dir: str | os.PathLike[str],
                     evaluation: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``weights_dir/NAME.onnx`` from a finished Ultralytics run: conv kernels and biases stored as float16
    (``ship.to_fp16_storage``: float32 compute and I/O), sidecar with ``"trained": true``, the arch, the dataset
    manifest's sha256 and ``evaluation`` (measured by the caller on this very file, passed in a second call);
    ``weights_dir/manifest.json`` gets both files' sha256. No Ultralytics or torch needed (the main venv ships).

    Raises:
        ValueError: the run is not a finished Ultralytics run, or a bad name.
    """
    import onnx


    r, wd = Path(run), Path(weights_dir)
    if not name or "/" in name or name.startswith(".") or name.endswith(".onnx"):
        raise ValueError(f"--name must be a plain file stem like 'yolo11n-target-rgb', got {name!r}")
    src = r / "model.onnx"
    side = read_sidecar(src) if src.is_file() else None
    if side is None or side.get("trained") is not True or side.get("arch") not in ULTRALYTICS_ARCHS:
        raise ValueError(f"--run {r} is not a finished Ultralytics detector run (needs model.onnx and its trained "
                         f"sidecar)")
    wd.mkdir(parents=True, exist_ok=True)
    out = wd / f"{name}.onnx"
    write_bytes_atomic(out, to_fp16_storage(onnx.load(str(src))).SerializeToString())
    fields = {k: side.get(k) for k in ("arch", "input_kind", "dataset", "dataset_manifest_sha256",
                                       "ultralytics_version", "param_count")}
    if isinstance(fields["dataset"], str):  # a run made before paths were written portable
        fields["dataset"] = paths.portable_path(fields["dataset"])
    fields.update(trained=True, storage="float16 conv kernels and biases, float32 compute and I/O",
                  source_run=paths.portable_path(r), source_onnx_sha256=side.get("sha256"))
    if evaluation is not None:
        fields["evaluation"] = evaluation
        if isinstance(evaluation.get("file"), str):
            fields["evaluation"] = {**evaluation, "file": paths.portable_path(evaluation["file"])}
    write_sidecar(out, fields)
    update_dir_manifest(wd, [out.name, sidecar_path(out).name])
    return {"onnx": out, "sidecar": sidecar_path(out)}
