"""The ultralytics data file `train.py` writes for a dataset root."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training"))

from train import dataset_yaml  # noqa: E402


def entries(yaml: Path) -> dict:
    return dict(line.split(": ", 1) for line in yaml.read_text().splitlines() if ": " in line)


def test_released_layout_validates_on_test(tmp_path):
    for split in ("train", "test"):
        (tmp_path / "data" / "dataset" / split).mkdir(parents=True)
    yaml = entries(dataset_yaml(tmp_path / "data", None, tmp_path))
    assert yaml["val"] == str(tmp_path / "data" / "dataset" / "test")


def test_train_only_root_gets_a_short_absolute_val_list(tmp_path, monkeypatch):
    train = tmp_path / "aug" / "dataset" / "train"
    train.mkdir(parents=True)
    images = [str(train / f"seq{k:02}_frame1.jpg") for k in range(40)]
    listing = tmp_path / "list.txt"
    listing.write_text("\n".join(images) + "\n")
    # A relative output folder, as `cargo xtask train --out target/...` passes it.
    monkeypatch.chdir(tmp_path)
    Path("out").mkdir()
    yaml = entries(dataset_yaml(tmp_path / "aug", listing, Path("out")))
    val = Path(yaml["val"])
    assert val.is_absolute()
    assert val.read_text().split() == images[:32]
    assert yaml["train"] == str(listing)


def test_hyperparameters_are_typed():
    from train import parse_hyp

    assert parse_hyp(["mixup=0.1", "degrees=5", "cos_lr=true", "optimizer=SGD"]) == {
        "mixup": 0.1,
        "degrees": 5,
        "cos_lr": True,
        "optimizer": "SGD",
    }


def test_malformed_hyperparameter_names_itself():
    import pytest
    from train import parse_hyp

    with pytest.raises(SystemExit, match="'mixup'"):
        parse_hyp(["mixup"])
