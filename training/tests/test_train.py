"""The ultralytics data file `train.py` writes for a dataset root."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training"))

from train import dataset_yaml  # noqa: E402


def entries(yaml: Path) -> dict:
    return dict(line.split(": ", 1) for line in yaml.read_text().splitlines() if ": " in line)


def test_released_layout_validates_on_test_through_links_in_the_run(tmp_path):
    for split in ("train", "test"):
        folder = tmp_path / "data" / "dataset" / split
        folder.mkdir(parents=True)
        for name in ("b.jpg", "a.jpg", "a.txt", "a.xml"):
            (folder / name).write_text("")
    yaml = entries(dataset_yaml(tmp_path / "data", None, tmp_path / "run"))
    # ultralytics writes its label cache beside the labels' folder, and resolves a folder
    # entry (links too): both splits are lists of images through links in the run.
    view = tmp_path / "run" / "dataset"
    for split, key in (("test", "val"), ("train", "train")):
        assert Path(yaml[key]).read_text().split() == [str(view / split / n) for n in ("a.jpg", "b.jpg")]
        assert (view / split).is_symlink()
        assert (view / split).resolve() == (tmp_path / "data" / "dataset" / split).resolve()


def test_train_only_root_gets_a_short_absolute_val_list(tmp_path, monkeypatch):
    train = tmp_path / "aug" / "dataset" / "train"
    train.mkdir(parents=True)
    names = [f"seq{k:02}_frame1.jpg" for k in range(40)]
    elsewhere = str(tmp_path / "other" / "x.jpg")
    listing = tmp_path / "list.txt"
    listing.write_text("\n".join([str(train / n) for n in names] + [elsewhere]) + "\n")
    # A relative output folder, as `cargo xtask train --out target/...` passes it.
    monkeypatch.chdir(tmp_path)
    Path("out").mkdir()
    yaml = entries(dataset_yaml(tmp_path / "aug", listing, Path("out")))
    viewed = [str(tmp_path / "out" / "dataset" / "train" / n) for n in names]
    val = Path(yaml["val"])
    assert val.is_absolute()
    assert val.read_text().split() == viewed[:32]
    # The training list goes through the same links; a path outside the dataset stays.
    assert Path(yaml["train"]).read_text().split() == viewed + [elsewhere]
    assert sorted(viewed) == [str(tmp_path / "out" / "dataset" / "train" / n) for n in sorted(names)]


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


def test_resume_prefers_the_run_then_the_committed_copy(tmp_path):
    import pytest
    import torch
    from train import resume_checkpoint

    run, committed = tmp_path / "run", tmp_path / "models" / "x.pt"
    with pytest.raises(SystemExit, match="neither"):
        resume_checkpoint(run, committed)
    committed.parent.mkdir(parents=True)
    torch.save({"epoch": 7}, committed)
    last = resume_checkpoint(run, committed)
    assert last == run / "weights" / "last.pt"
    assert last.read_bytes() == committed.read_bytes()
    last.write_bytes(b"newer")
    assert resume_checkpoint(run, committed).read_bytes() == b"newer"


def test_runs_live_outside_the_clone(monkeypatch, tmp_path):
    from train import runs_dir

    monkeypatch.setenv("UWNAV_TRAIN_DIR", str(tmp_path))
    assert runs_dir() == tmp_path
    monkeypatch.delenv("UWNAV_TRAIN_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert runs_dir() == tmp_path / "cache" / "uwnav" / "train"


def test_saved_checkpoint_is_smaller_and_still_resumes(tmp_path):
    import torch
    from train import save_checkpoint

    weight = torch.nn.Parameter(torch.randn(64, 64))
    optimizer = torch.optim.AdamW([weight], lr=1e-3)
    weight.grad = torch.randn(64, 64)
    optimizer.step()
    last, out = tmp_path / "last.pt", tmp_path / "committed" / "run.pt"
    torch.save({"epoch": 3, "optimizer": optimizer.state_dict()}, last)
    save_checkpoint(last, out)
    assert out.stat().st_size < last.stat().st_size
    saved = torch.load(out, weights_only=False)
    assert saved["epoch"] == 3
    state = saved["optimizer"]["state"][0]
    assert state["exp_avg"].dtype == torch.bfloat16
    # torch casts the moments back to the parameter's dtype when an optimizer loads them.
    resumed = torch.optim.AdamW([weight], lr=1e-3)
    resumed.load_state_dict(saved["optimizer"])
    moment = resumed.state[weight]["exp_avg"]
    assert moment.dtype == torch.float32
    assert torch.allclose(moment, optimizer.state[weight]["exp_avg"], rtol=1e-2, atol=1e-6)


def test_a_committed_checkpoint_carries_how_the_run_began(tmp_path):
    import json

    import torch
    from train import resume_checkpoint, save_checkpoint

    run = tmp_path / "run"
    (run / "weights").mkdir(parents=True)
    torch.save({"epoch": 5, "optimizer": None}, run / "weights" / "last.pt")
    start = {"hyp": {"mixup": 0.15}, "oversample": {"1": 3}, "paste": {}}
    (run / "uwnav-start.json").write_text(json.dumps(start))
    (run / "uwnav-legs.json").write_text("[10.0, 20.0]")
    committed = tmp_path / "models" / "run.pt"
    save_checkpoint(run / "weights" / "last.pt", committed)
    # A fresh machine: the cache is gone, the committed copy restores the records too.
    fresh = tmp_path / "fresh"
    resume_checkpoint(fresh, committed)
    assert json.loads((fresh / "uwnav-start.json").read_text()) == start
    assert json.loads((fresh / "uwnav-legs.json").read_text()) == [10.0, 20.0]


def test_oversampling_repeats_the_images_of_a_class_by_its_largest_factor(tmp_path):
    from train import oversampled_list, parse_oversample

    labels = {"a": "0 0.5 0.5 0.1 0.1\n", "b": "1 0.5 0.5 0.1 0.1\n0 0.2 0.2 0.1 0.1\n", "c": "2 0.5 0.5 0.2 0.2\n", "d": ""}
    images = []
    for stem, text in labels.items():
        (tmp_path / f"{stem}.txt").write_text(text)
        images.append(str(tmp_path / f"{stem}.jpg"))
    images.append(str(tmp_path / "unlabelled.jpg"))
    listing = tmp_path / "list.txt"
    listing.write_text("\n".join(images) + "\n")
    factors = parse_oversample(["bio=3", "2=2"])
    assert factors == {1: 3, 2: 2}
    out = oversampled_list(listing, factors, tmp_path).read_text().split()
    counts = {Path(i).stem: out.count(i) for i in images}
    assert counts == {"a": 1, "b": 3, "c": 2, "d": 1, "unlabelled": 1}


def test_a_malformed_oversample_names_itself():
    import pytest
    from train import parse_oversample

    for bad in ["bio", "fish=2", "bio=0", "1=1.5", "=2"]:
        with pytest.raises(SystemExit, match="--oversample"):
            parse_oversample([bad])


def test_class_weights_of_the_classification_loss_are_parsed_and_malformed_ones_named():
    import pytest
    from train import parse_cls_weight

    assert parse_cls_weight(["bio=3", "2=1.5"]) == {1: 3.0, 2: 1.5}
    for bad in ["bio", "bio=0", "bio=-1", "bio=nan", "bio=inf", "fish=2", "bio=x"]:
        with pytest.raises(SystemExit, match="--cls-weight"):
            parse_cls_weight([bad])
