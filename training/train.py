"""Train a 3-class Trash-ICRA19 detector from scratch and export it to ONNX for uw-detect.

Run through `cargo xtask train`, which owns the virtual environment. Writes, under --out:
`<name>.onnx`, `<name>.pt` and `<name>.json` (architecture, image size, epochs, split, seed,
training time, hardware).

The ultralytics run folder (checkpoints every epoch) lives outside the clone, in
`$UWNAV_TRAIN_DIR/<name>` (default `~/.cache/uwnav/train/<name>`), so a run survives a fresh
checkout. `--resume` continues it from `weights/last.pt` with the full run's learning-rate
schedule and epoch count (ultralytics' own resume: optimizer, EMA and epoch come from the
checkpoint); when the cache is gone, from the copy `--checkpoint-dir/<name>.pt` that
`--save-checkpoint` writes for committing.
"""

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault("YOLO_OFFLINE", "1")  # nothing may be downloaded at run time

NAMES = {0: "plastic", 1: "bio", 2: "rov"}

# The committed compact checkpoints (`--save-checkpoint`), one per run name.
CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "models" / "checkpoints"


def runs_dir() -> Path:
    """Where ultralytics run folders live: outside the clone, kept across checkouts."""
    env = os.environ.get("UWNAV_TRAIN_DIR")
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    return Path(cache) / "uwnav" / "train"


# What train.py records of a run beside ultralytics' own files: how it began (hyperparameters,
# loss weights, sampling) and the wall-clock seconds of each leg. A committed checkpoint
# carries them, so a run resumed on a fresh machine samples as it began and says so.
RUN_RECORDS = ("uwnav-start.json", "uwnav-legs.json")


def resume_checkpoint(run: Path, committed: Path) -> Path:
    """The checkpoint a `--resume` continues from: the run's own `last.pt`, else the committed
    compact copy, restored into the run folder (ultralytics resumes in the folder of the file)
    with the run's records."""
    last = run / "weights" / "last.pt"
    if last.is_file():
        return last
    if committed.is_file():
        import torch

        last.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(committed, last)
        records = torch.load(committed, map_location="cpu", weights_only=False).get("uwnav_records") or {}
        for name, record in records.items():
            if name in RUN_RECORDS and not (run / name).is_file():
                (run / name).write_text(json.dumps(record))
        print(f"train.py: no {last}; resuming from the committed {committed}")
        return last
    raise SystemExit(f"--resume: neither {last} nor {committed} exists; start the run without --resume")


def save_checkpoint(last: Path, out: Path) -> None:
    """A resumable copy of the run's `last.pt` small enough to commit: the optimizer's
    full-precision moment buffers (AdamW's exp_avg and exp_avg_sq, which ultralytics keeps in
    float32) stored as bfloat16, whose range is float32's, so nothing underflows. torch casts
    them back to the parameters' dtype on resume. For yolov8n: 30 MB to about 18 MB."""
    import torch

    if not last.is_file():
        raise SystemExit(f"--save-checkpoint: no {last} yet")
    ckpt = torch.load(last, map_location="cpu", weights_only=False)
    for buffers in (ckpt.get("optimizer") or {}).get("state", {}).values():
        for key, value in buffers.items():
            if key != "step" and torch.is_tensor(value) and value.dtype == torch.float32:
                buffers[key] = value.to(torch.bfloat16)
    run = last.parent.parent
    ckpt["uwnav_records"] = {n: json.loads((run / n).read_text()) for n in RUN_RECORDS if (run / n).is_file()}
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, out)
    print(f"train.py: wrote {out} ({out.stat().st_size / 1e6:.1f} MB, epoch {ckpt.get('epoch')})")


# The image files of a split folder (Trash-ICRA19 has JPEGs beside its labels).
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp"}


def dataset_view(split_dir: Path, out: Path) -> Path:
    """`out/dataset`: a folder of links to the splits' folders. ultralytics writes its label
    cache beside the labels' folder (`<split>.cache`), which would be the shared, read-only
    dataset; through the links it lands in the run's folder. Paths through the links sort as
    the originals do, so the run is the same."""
    view = out / "dataset"
    view.mkdir(parents=True, exist_ok=True)
    for split in ("train", "val", "test"):
        link, target = view / split, (split_dir / split).resolve()
        if target.is_dir() and not (link.is_symlink() and link.resolve() == target):
            if link.is_symlink():
                link.unlink()
            link.symlink_to(target, target_is_directory=True)
    return view


def folder_list(folder: Path, path: Path) -> Path:
    """A list file of the images in `folder`, by their paths through it."""
    images = sorted(str(p) for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    path.write_text("".join(f"{i}\n" for i in images))
    return path


def viewed_list(train_list: Path, split_dir: Path, view: Path, out: Path) -> Path:
    """The image list with paths into the dataset's splits taken through `view`."""
    prefix = str(split_dir.resolve()) + os.sep
    lines = [
        str(view / image[len(prefix):]) if image.startswith(prefix) else image
        for image in (str(Path(i).resolve()) for i in train_list.read_text().split())
    ]
    path = out / "train-list.txt"
    path.write_text("".join(f"{i}\n" for i in lines))
    return path


def dataset_yaml(data: Path, train_list: Path | None, out: Path) -> Path:
    """An ultralytics data file over the released layout (labels sit beside the images), read
    through links in `out` ([`dataset_view`]) so that nothing is written beside the data."""
    # Absolute: ultralytics resolves a relative entry against `path`, the data root. Every
    # entry is a list file: ultralytics resolves a folder entry, links and all, and would write
    # its cache beside the shared data again; a list's lines it takes as they are.
    out = Path(os.path.abspath(out))
    split_dir = dataset_view(data / "dataset", out)
    if train_list:
        train_list = viewed_list(train_list, data / "dataset", split_dir, out)
    train = train_list or folder_list(split_dir / "train", out / "train-list.txt")
    val = next((split_dir / d for d in ("val", "test") if (split_dir / d).is_dir()), None)
    if val is not None:
        val = folder_list(val, out / "val-list.txt")
    else:
        # An augmented root may hold only train. ultralytics wants a val entry and validates
        # once at the end even with val=False: 32 training images keep that to seconds (our
        # figures come from `cargo xtask eval detect`, not from this).
        val = out / "val-list.txt"
        val.write_text("".join(f"{i}\n" for i in Path(train).read_text().split()[:32]))
    text = f"path: {data}\ntrain: {train}\nval: {val}\nnames:\n" + "".join(
        f"  {k}: {v}\n" for k, v in NAMES.items()
    )
    path = out / "data.yaml"
    path.write_text(text)
    return path


def class_of(key: str) -> int | None:
    """A class id from its name or number (`bio` or `1`); None for neither."""
    ids = {v: k for k, v in NAMES.items()}
    return ids.get(key, int(key) if key.isdigit() else None)


def parse_class_pairs(pairs: list[str], flag: str, name: str, value_of, rule: str) -> dict:
    """`CLASS=VALUE` pairs of `flag` (a class id or name; `value_of` gives the value, or None
    where it breaks `rule`)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        cls = class_of(key)
        parsed = value_of(value) if sep else None
        if cls not in NAMES or parsed is None:
            raise SystemExit(f"{flag} {pair!r}: expected CLASS={name}, CLASS one of "
                             f"{', '.join(f'{k} ({v})' for k, v in NAMES.items())}, {name} {rule}")
        out[cls] = parsed
    return out


def float_within(value: str, low: float, high: float, high_included: bool) -> float | None:
    """`value` as a float in (low, high] or (low, high); None otherwise (NaN included)."""
    try:
        x = float(value)
    except ValueError:
        return None
    return x if low < x and (x <= high if high_included else x < high) else None


def parse_oversample(pairs: list[str]) -> dict[int, int]:
    """`CLASS=FACTOR` pairs (a class id or name, a whole factor of at least 1)."""
    return parse_class_pairs(pairs, "--oversample", "FACTOR",
                             lambda v: int(v) if v.isdigit() and int(v) >= 1 else None, "1 or more")


def parse_paste(pairs: list[str]) -> dict[int, float]:
    """`CLASS=P` pairs (a class id or name, a probability in (0, 1])."""
    return parse_class_pairs(pairs, "--paste", "P", lambda v: float_within(v, 0.0, 1.0, True), "in (0, 1]")


def parse_cls_weight(pairs: list[str]) -> dict[int, float]:
    """`CLASS=W` pairs (a class id or name, a finite weight above 0)."""
    return parse_class_pairs(pairs, "--cls-weight", "W",
                             lambda v: float_within(v, 0.0, float("inf"), False), "above 0")


def oversampled_list(train_list: Path, factors: dict[int, int], out: Path) -> Path:
    """The image list with each image repeated by the largest factor of the classes it shows
    (darknet labels beside the images; an image without a label file shows none): class-
    balanced sampling by repetition, so each epoch sees those images more often."""
    lines = []
    for image in train_list.read_text().split():
        label = Path(image).with_suffix(".txt")
        shown = {int(row.split()[0]) for row in label.read_text().splitlines() if row.strip()} if label.is_file() else set()
        lines += [image] * max([factors.get(c, 1) for c in shown] + [1])
    path = out / "train-oversampled.txt"
    path.write_text("".join(f"{i}\n" for i in lines))
    return path


def model_config(arch: str) -> str:
    if arch == "yolov8n":
        return "yolov8n.yaml"
    if arch == "uw-yolov8n":
        sys.path.insert(0, str(Path(__file__).parent))
        import uw_modules  # noqa: F401  (registers the paper's modules with ultralytics)

        return str(Path(__file__).parent / "uw-yolov8n.yaml")
    raise SystemExit(f"unknown --arch {arch} (yolov8n or uw-yolov8n)")


# Training settings this script passes itself; `--hyp` may not override them.
OWN_SETTINGS = {
    "data", "imgsz", "epochs", "time", "close_mosaic", "batch", "seed", "deterministic", "device",
    "workers", "cache", "pretrained", "plots", "val", "amp", "project", "name", "exist_ok", "trainer",
}


def parse_hyp(pairs: list[str]) -> dict:
    """`KEY=VALUE` pairs as ultralytics keyword arguments, numbers and booleans typed."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--hyp {pair!r}: expected KEY=VALUE")
        if value in ("True", "False", "true", "false"):
            out[key] = value.lower() == "true"
            continue
        try:
            out[key] = int(value)
        except ValueError:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--arch", default="yolov8n")
    p.add_argument("--data", type=Path, required=True, help="Trash-ICRA19 root")
    p.add_argument("--train-list", type=Path, help="image list (for the sequence holdout)")
    p.add_argument("--split-name", default="train")
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument(
        "--hours",
        type=float,
        default=None,
        help="train for this wall-clock budget instead (ultralytics `time`: the epoch count and "
        "learning-rate schedule are fitted to it after the first epoch)",
    )
    p.add_argument(
        "--close-mosaic",
        type=int,
        default=10,
        help="epochs at the end trained without mosaic (ultralytics default 10; a run shorter "
        "than that keeps mosaic throughout)",
    )
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--workers", type=int, default=2, help="data-loader processes (2 for the 2-core machine)")
    p.add_argument(
        "--cache",
        choices=["none", "ram", "disk"],
        default="none",
        help="ultralytics' image cache: `ram` where memory allows and the loader is the bottleneck (a GPU)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--name", default=None)
    p.add_argument(
        "--class-weights",
        default=None,
        help="box-loss weight per class, e.g. 1,1.5,1.5 (default: 1,1.5,1.5 for uw-yolov8n, none for yolov8n)",
    )
    p.add_argument(
        "--occlusion-weight",
        type=float,
        default=None,
        help="box-loss factor for occluded boxes (VOC truncated flag; default 1.5 for uw-yolov8n, 1 for yolov8n)",
    )
    p.add_argument("--boxes", type=Path, help="per-image boxes with occlusion flags (uwnav-eval list --boxes)")
    p.add_argument(
        "--hyp",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an ultralytics training hyper-parameter, e.g. mixup=0.1 (repeatable; ultralytics "
        "rejects unknown keys)",
    )
    p.add_argument(
        "--oversample",
        action="append",
        default=[],
        metavar="CLASS=FACTOR",
        help="repeat the training images that show CLASS (id or name) FACTOR times, e.g. bio=3 "
        "(repeatable; needs --train-list, which cargo xtask train passes; a resumed run keeps its own)",
    )
    p.add_argument(
        "--paste",
        action="append",
        default=[],
        metavar="CLASS=P",
        help="with probability P per training image, paste a crop of a CLASS box from the "
        "training images (box copy-paste, training/box_paste.py), e.g. bio=0.5 (repeatable; "
        "needs --train-list; a resumed run keeps its own)",
    )
    p.add_argument(
        "--cls-weight",
        action="append",
        default=[],
        metavar="CLASS=W",
        help="weight of CLASS's positive term in the classification loss, e.g. bio=3 "
        "(repeatable; any network; a resumed run keeps its own)",
    )
    p.add_argument("--out", type=Path, help="where the ONNX, .pt and .json go (not with --save-checkpoint)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run --name from its last checkpoint (the full run's schedule)",
    )
    p.add_argument(
        "--save-checkpoint",
        action="store_true",
        help="only copy the run's latest checkpoint to --checkpoint-dir/<name>.pt (for committing)",
    )
    p.add_argument("--checkpoint-dir", type=Path, default=CHECKPOINT_DIR)
    a = p.parse_args()

    from ultralytics import YOLO
    import torch

    name = a.name or (f"{a.arch}-{a.imgsz}-h{a.hours:g}" if a.hours else f"{a.arch}-{a.imgsz}-e{a.epochs}")
    project = runs_dir()
    run = project / name
    committed = a.checkpoint_dir / f"{name}.pt"
    if a.save_checkpoint:
        save_checkpoint(run / "weights" / "last.pt", committed)
        return
    if a.out is None:
        raise SystemExit("--out is needed to train")
    a.out.mkdir(parents=True, exist_ok=True)
    run.mkdir(parents=True, exist_ok=True)
    start_file, legs_file = (run / n for n in RUN_RECORDS)
    config = model_config(a.arch)  # registers the paper's modules before a checkpoint loads
    checkpoint = resume_checkpoint(run, committed) if a.resume else None
    # A resumed run samples as it began, whatever this command line says.
    begun_file = json.loads(start_file.read_text()) if a.resume and start_file.is_file() else {}
    oversample = {int(k): v for k, v in begun_file.get("oversample", {}).items()} if a.resume else parse_oversample(a.oversample)
    paste = {int(k): v for k, v in begun_file.get("paste", {}).items()} if a.resume else parse_paste(a.paste)
    cls_weight = {int(k): v for k, v in begun_file.get("cls_weight", {}).items()} if a.resume else parse_cls_weight(a.cls_weight)
    if (oversample or paste) and not a.train_list:
        raise SystemExit("--oversample and --paste need --train-list (cargo xtask train passes it)")
    train_list = oversampled_list(a.train_list, oversample, run) if oversample else a.train_list
    data = dataset_yaml(a.data.resolve(), train_list, run)
    if checkpoint:
        model = YOLO(str(checkpoint))
    elif (run / "weights" / "last.pt").is_file():
        raise SystemExit(f"{run} holds a run already: add --resume, or pick another --name")
    else:
        model = YOLO(config)
    improved = a.arch == "uw-yolov8n"
    weights = a.class_weights or ("1,1.5,1.5" if improved else None)
    occlusion = a.occlusion_weight if a.occlusion_weight is not None else (1.5 if improved else 1.0)
    if occlusion != 1.0 and not a.boxes:
        raise SystemExit("--occlusion-weight needs --boxes (cargo xtask train writes them)")
    hyp = parse_hyp(a.hyp)
    own = set(hyp) & OWN_SETTINGS
    if own:
        raise SystemExit(f"--hyp {', '.join(sorted(own))}: set by train.py's own flags")
    extra = dict(hyp)
    sys.path.insert(0, str(Path(__file__).parent))
    from ultralytics.models.yolo.detect import DetectionTrainer

    trainer_class = None
    if weights or occlusion != 1.0 or cls_weight:
        from uw_loss import use_uw_loss

        class_weights = [float(w) for w in (weights or "1,1,1").split(",")]
        cls_positive = [cls_weight.get(c, 1.0) for c in sorted(NAMES)]
        trainer_class = use_uw_loss(DetectionTrainer, class_weights, occlusion, str(a.boxes) if a.boxes else None, cls_positive)
    for cls, prob in paste.items():
        from box_paste import use_box_paste

        trainer_class = use_box_paste(trainer_class or DetectionTrainer, a.train_list, cls, prob, a.seed)
    if trainer_class:
        extra["trainer"] = trainer_class
    # What a fresh start was given, so the metadata of a resumed run says how it began, and
    # the wall-clock time of every leg, so it says what the whole run cost.
    if not a.resume:
        start_file.write_text(json.dumps({"hyp": hyp, "class_weights": weights, "occlusion": occlusion, "oversample": oversample, "paste": paste, "cls_weight": cls_weight}))
        legs_file.write_text("[]")
    begun = begun_file or (json.loads(start_file.read_text()) if start_file.is_file() else {"hyp": hyp})
    start = time.time()
    if a.resume:
        # ultralytics takes every setting from the checkpoint; the data file is rewritten above
        # at the same path, and a custom trainer is not stored in it, so it is passed again.
        trainer = {"trainer": extra["trainer"]} if "trainer" in extra else {}
        model.train(resume=True, data=str(data), **trainer)
    else:
        model.train(
            **extra,
            data=str(data),
            imgsz=a.imgsz,
            epochs=a.epochs,
            **({"time": a.hours} if a.hours else {}),
            close_mosaic=a.close_mosaic,
            batch=a.batch,
            seed=a.seed,
            deterministic=True,
            device=a.device,
            workers=a.workers,
            cache=False if a.cache == "none" else a.cache,
            pretrained=False,
            plots=False,
            val=False,
            amp=a.device != "cpu",
            project=str(project),
            name=name,
            exist_ok=True,
        )
    legs = (json.loads(legs_file.read_text()) if legs_file.is_file() else []) + [round(time.time() - start, 1)]
    legs_file.write_text(json.dumps(legs))
    best = run / "weights" / "last.pt"
    trained = YOLO(str(best))
    onnx = Path(trained.export(format="onnx", imgsz=a.imgsz, simplify=True, dynamic=False))
    shutil.copy(onnx, a.out / f"{name}.onnx")
    shutil.copy(best, a.out / f"{name}.pt")
    params = sum(t.numel() for t in trained.model.parameters())
    # With --hours the trainer picks the epoch count. results.csv numbers each finished epoch;
    # the last number, not the row count: a resumed run's file may start part way.
    results = run / "results.csv"
    rows = results.read_text().splitlines()[1:] if results.is_file() else []
    epochs = int(float(rows[-1].split(",")[0])) if rows else a.epochs
    meta = {
        "architecture": a.arch,
        "imgsz": a.imgsz,
        "epochs": epochs,
        "time_budget_hours": a.hours,
        "close_mosaic": a.close_mosaic,
        "batch": a.batch,
        "split": a.split_name,
        "seed": a.seed,
        "params_torch": params,
        "training_seconds": round(sum(legs), 1),
        "training_legs": len(legs),
        "hardware": f"{a.device}: {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, torch {torch.__version__}",
        "trainer": "ultralytics (AGPL-3.0), from scratch, no pretrained weights",
        "box_loss_class_weights": weights,
        "box_loss_occlusion_weight": occlusion,
        "hyperparameters": begun["hyp"] or "ultralytics defaults",
        "oversample": {NAMES[c]: f for c, f in oversample.items()} or None,
        "box_paste": {NAMES[c]: p for c, p in paste.items()} or None,
        "cls_loss_positive_weights": {NAMES[c]: w for c, w in cls_weight.items()} or None,
    }
    (a.out / f"{name}.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
