"""Bad input and I/O faults against every entry point: one ``error:`` line (the last), exit status 2, no
traceback, nothing presented as complete (issue 21's classes, one table per command).

Rows run in-process through the console scripts' ``main`` (a subprocess costs seconds of start-up each);
a few run as real subprocesses to check the process boundary itself (exit status, stderr's last line).
"""

from __future__ import annotations

import errno
import importlib
import logging
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def run_main(module: str, *args: str, monkeypatch: pytest.MonkeyPatch, capsys) -> tuple[int, str, str]:
    """``python -m <module> args`` in-process: (exit status, stdout, stderr)."""
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    mod = importlib.import_module(module)
    monkeypatch.setattr(sys, "argv", [module, *args])
    # an earlier in-process Hydra run left root handlers on a captured (now closed) stderr
    monkeypatch.setattr(logging.getLogger(), "handlers", [])
    capsys.readouterr()
    try:
        (mod.main if not module.startswith("data_prep") else lambda: mod.run_main(mod.main))()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        GlobalHydra.instance().clear()
    out, err = capsys.readouterr()
    return code, out, err


def last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else ""


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    """A 6-frame TUM-layout folder (the oracle's input)."""
    from data_prep.synthetic.generate import build_sequence, write_sequence

    out = tmp_path_factory.mktemp("bad") / "seq"
    write_sequence(build_sequence("orbit", 6, 0, 16, 12), out)
    return out


@pytest.fixture(scope="module")
def evil(tmp_path_factory) -> tuple[Path, Path]:
    """A ``.ckpt`` whose unpickling would create a marker file (it must never be unpickled)."""
    root = tmp_path_factory.mktemp("evil")
    marker = root / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path = root / "last.ckpt"
    with open(path, "wb") as f:
        pickle.dump({"state_dict": {}, "x": Payload()}, f)
    return path, marker


def _vo(seq: Path, out: Path, *extra: str) -> list[str]:
    return [f"input={seq}", "model=oracle", f"hydra.run.dir={out}", "progress=false", *extra]


# (id, extra overrides, expected start of the last line) -- impossible settings and config mistakes
VO_ROWS = [
    ("stride0", ["stride=0"], "error: stride=0 is not allowed"),
    ("inverted", ["start=5", "end=2"], "error: start=5 is above end=2"),
    ("res0", ["resolution=[0,3]"], "error: resolution=[0, 3] is not allowed"),
    ("voxel", ["ply.voxel_size=-1"], "error: ply.voxel_size=-1 is not allowed"),
    ("conf", ["ply.conf_threshold=2"], "error: ply.conf_threshold=2 is not allowed"),
    ("window", ["map_every=0"], "error: VO config: map_every must be >= 1"),
    ("typo", ["strid=2"], "error: configuration: Could not override 'strid'"),
    ("group", ["model=nope"], "error: configuration: In 'recipe/vo': Could not find 'model/nope'"),
    ("intrinsics", ['intrinsics="1,2,3"'], "error: intrinsics=1,2,3: 3 numbers"),
    ("intrinsics-file", ["intrinsics=/nonexistent/calibration.txt"],
     "error: intrinsics=/nonexistent/calibration.txt: no such file"),
]


@pytest.mark.parametrize("extra,expected", [r[1:] for r in VO_ROWS], ids=[r[0] for r in VO_ROWS])
def test_vo_refuses_at_start(extra, expected, seq, tmp_path, monkeypatch, capsys):
    code, _, err = run_main("amb3r.cli.vo", *_vo(seq, tmp_path / "o", *extra), monkeypatch=monkeypatch,
                            capsys=capsys)
    assert code == 2 and last_line(err).startswith(expected), err[-800:]
    assert "Traceback" not in err and not (tmp_path / "o" / "summary.json").exists()


SETTINGS_ROWS = [
    ("amb3r.cli.sfm", ["resolution=[0,0]"], "error: resolution=[0, 0] is not allowed"),
    ("amb3r.cli.reconstruct", ["preprocess=foo"], "error: preprocess='foo' is not allowed"),
    ("amb3r.cli.reconstruct", ["max_points=-3"], "error: max_points=-3 is not allowed"),
    ("amb3r.cli.train", ["data.views=[0,0]"], "error: data.views=[0, 0] is not allowed"),
    ("amb3r.cli.train", ["task.optimizer.lr=-1"], "error: task.optimizer.lr=-1 is not allowed"),
    ("amb3r.cli.train", ["data.batch_size=0"], "error: data.batch_size=0 is not allowed"),
    ("amb3r.cli.train", ["trainer.max_step=3"], "error: configuration: Could not override"),
    ("amb3r.cli.eval", ["mode=ate", "format=foo"], "error: format='foo' is not allowed"),
    ("amb3r.cli.eval", ["mode=ate", "max_diff=0"], "error: max_diff=0 is not allowed"),
]


@pytest.mark.parametrize("module,extra,expected", SETTINGS_ROWS,
                         ids=[f"{r[0].split('.')[-1]}-{r[1][-1]}" for r in SETTINGS_ROWS])
def test_every_recipe_refuses_impossible_settings(module, extra, expected, seq, tmp_path, monkeypatch,
                                                  capsys):
    args = [f"hydra.run.dir={tmp_path / 'o'}", *extra]
    if module in ("amb3r.cli.sfm", "amb3r.cli.reconstruct"):
        args += [f"input={seq}", "model=oracle"]
    code, _, err = run_main(module, *args, monkeypatch=monkeypatch, capsys=capsys)
    assert code == 2 and last_line(err).startswith(expected), err[-800:]
    assert "Traceback" not in err


@pytest.mark.parametrize("overrides,expected", [
    (["data.views=[5,2]"], "data.views=[5, 2] is not allowed: data.views must be [min, max] integers"),
    (["data.resolutions=[[0,14]]"], "data.resolutions=[[0, 14]] is not allowed"),
    (["trainer.max_epochs=0"], "trainer.max_epochs=0 is not allowed: trainer.max_epochs must be an integer"),
    (["task.optimizer.min_lr=1", "task.optimizer.lr=0.1"], "task.optimizer.min_lr=1 is above"),
    (["data.sample.jitter_p=1.5"], "data.sample.jitter_p=1.5 is not allowed"),
    (["trainer.accumulate_grad_batches=0"], "trainer.accumulate_grad_batches=0 is not allowed"),
    (["trainer.max_steps=3", "trainer.limit_train_batches=2", "trainer.val_check_interval=1"], None),
    (["task=frontend", "task.trainable=encoder"], "task.trainable='encoder' is not allowed"),
    (["task=frontend", "task.trainable=heads"], None),
])
def test_train_schema(overrides, expected):
    """The train schema on the composed config (no run): every Trainer flag is settable without ``+``."""
    from hydra import compose, initialize_config_dir

    from amb3r.cli._common import config_dir
    from amb3r.cli.settings import validate
    from amb3r.errors import InputError

    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    if expected is None:
        validate("train", cfg)
        return
    with pytest.raises(InputError) as exc:
        validate("train", cfg)
    assert str(exc.value).startswith(expected), exc.value


def test_non_ascii_unquoted_path_says_how_to_quote(seq, tmp_path, monkeypatch, capsys):
    code, _, err = run_main("amb3r.cli.vo", f"input={tmp_path}/données", "model=oracle",
                            f"hydra.run.dir={tmp_path / 'o'}", monkeypatch=monkeypatch, capsys=capsys)
    assert code == 2 and "non-ASCII" in last_line(err) and "'input=\"" in last_line(err), err


def test_run_dir_equal_to_the_input_is_refused(seq, tmp_path, monkeypatch, capsys):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(seq, copy)
    before = {p.relative_to(copy): p.stat().st_mtime_ns for p in copy.rglob("*")}
    code, _, err = run_main("amb3r.cli.reconstruct", f"input={copy}", "model=oracle", f"hydra.run.dir={copy}",
                            monkeypatch=monkeypatch, capsys=capsys)
    assert code == 2 and "is the input input=" in last_line(err), err
    after = {p.relative_to(copy): p.stat().st_mtime_ns for p in copy.rglob("*")}
    assert all(after[k] == v for k, v in before.items()), "an input file was rewritten"


# (id, module, arguments given the 6-frame sequence and the output folder)
IO_ROWS = [
    ("vo", "amb3r.cli.vo", lambda s, o: _vo(s, o)),
    ("sfm", "amb3r.cli.sfm", lambda s, o: _vo(s, o)),
    ("reconstruct", "amb3r.cli.reconstruct", lambda s, o: _vo(s, o)),
    ("eval", "amb3r.cli.eval", lambda s, o: ["task=ate", f"est={s / 'groundtruth.txt'}",
                                            f"gt={s / 'groundtruth.txt'}", f"hydra.run.dir={o}"]),
    ("train", "amb3r.cli.train", lambda s, o: ["model=amb3r_tiny", f"hydra.run.dir={o}"]),
    ("generator", "data_prep.synthetic.__main__", lambda s, o: [f"out={o}", "frames=2", "width=16",
                                                                "height=12"]),
    ("converter", "data_prep.tum", lambda s, o: [f"src={s}", f"out={o}", "workers=1"]),
]


@pytest.mark.parametrize("module,args", [r[1:] for r in IO_ROWS], ids=[r[0] for r in IO_ROWS])
def test_read_only_output_is_one_line(module, args, seq, tmp_path, monkeypatch, capsys):
    """Class 1: an output folder on a read-only file system, in every command."""
    # root ignores file modes: simulate the read-only file system at the OS call Hydra and we use
    real = os.mkdir
    ro = str(tmp_path / "ro")

    def mkdir(name, *a, **k):
        if str(name).startswith(ro):
            raise OSError(errno.EROFS, "Read-only file system", str(name))
        return real(name, *a, **k)

    monkeypatch.setattr(os, "mkdir", mkdir)
    code, _, err = run_main(module, *args(seq, Path(ro) / "run"), monkeypatch=monkeypatch, capsys=capsys)
    line = last_line(err)
    assert code == 2 and line.startswith(f"error: {ro}") and "Read-only file system" in line, err[-600:]
    assert "Traceback" not in err


@pytest.mark.parametrize("module,args", [r[1:] for r in IO_ROWS], ids=[r[0] for r in IO_ROWS])
def test_a_file_where_the_output_folder_should_be(module, args, seq, tmp_path, monkeypatch, capsys):
    """Class 1: a file in the way of the output folder, in every command."""
    (tmp_path / "afile").write_text("x")
    where = tmp_path / "afile" / "run"
    code, _, err = run_main(module, *args(seq, where), monkeypatch=monkeypatch, capsys=capsys)
    line = last_line(err)
    assert code == 2 and line.startswith(f"error: {tmp_path / 'afile'}"), err[-600:]
    assert "Not a directory" in line
    assert line.endswith("a file is in the way where a folder is expected") and "Traceback" not in err


class _FullDisk:
    """A file whose ``write`` fails as a full disk does (ENOSPC, no file name of its own)."""

    def __init__(self, *a, **k):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def write(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self):
        pass


def _disk_full(monkeypatch) -> None:
    """Every atomic write (all of ``amb3r.io``'s writers, summary.json, shards' records) hits a full disk."""
    import amb3r.utils.files as files

    monkeypatch.setattr(files, "open", _FullDisk, raising=False)


DISK_FULL_ROWS = [r for r in IO_ROWS if r[0] != "train"]  # train: its export is atomic_open's too


@pytest.mark.parametrize("module,args", [r[1:] for r in DISK_FULL_ROWS], ids=[r[0] for r in DISK_FULL_ROWS])
def test_disk_full_mid_write_is_one_line_and_nothing_complete(module, args, seq, tmp_path, monkeypatch,
                                                              capsys):
    """Class 1: ENOSPC while writing: one line naming the file, exit 2, no summary.json, no temporary or
    half-written file under a final name."""
    _disk_full(monkeypatch)
    out = tmp_path / "o"
    code, _, err = run_main(module, *args(seq, out), monkeypatch=monkeypatch, capsys=capsys)
    line = last_line(err)
    assert code == 2 and line.startswith(f"error: {out}/") and "No space left on device" in line, err[-600:]
    assert "Traceback" not in err
    left = [p.name for p in out.rglob("*") if p.is_file() and p.suffix != ".log" and ".hydra" not in p.parts]
    assert "summary.json" not in left and not [n for n in left if n.endswith(".tmp")], left


@pytest.mark.parametrize("key", ["ckpt_path", "task.frontend_checkpoint"])
def test_untrusted_training_checkpoints_are_refused_before_loading(key, evil, tmp_path, monkeypatch, capsys):
    path, marker = evil
    args = [f"hydra.run.dir={tmp_path / 'o'}", "model=amb3r_tiny", f"{key}={path}"]
    code, _, err = run_main("amb3r.cli.train", *args, monkeypatch=monkeypatch, capsys=capsys)
    assert code == 2 and "refused to load" in last_line(err) and str(path) in last_line(err), err[-800:]
    assert not marker.exists(), "the payload ran"


def test_eval_odd_trajectories(tmp_path, monkeypatch, capsys):
    gt = tmp_path / "gt.txt"
    gt.write_text("".join(f"{t}.0 {t} {t % 2} 0 0 0 0 1\n" for t in range(1, 6)))
    binary = tmp_path / "traj.bin"
    binary.write_bytes(bytes(range(256)) * 8)
    dup = tmp_path / "dup.txt"
    dup.write_text(gt.read_text() + "1.0 9 9 9 0 0 0 1\n")
    huge = tmp_path / "huge.txt"
    huge.write_text("".join(f"{t}.0 {t}e300 {t % 2}e300 0 0 0 0 1\n" for t in range(1, 6)))
    rows = [(binary, "not a text trajectory file"), (huge, "gave a non-finite or zero result"),
            (tmp_path / "none.txt", "not found")]
    for est, expected in rows:
        code, out, err = run_main("amb3r.cli.eval", "mode=ate", f"est={est}", f"gt={gt}",
                                  f"hydra.run.dir={tmp_path / est.stem}", monkeypatch=monkeypatch,
                                  capsys=capsys)
        assert code == 2 and last_line(err).startswith("error:") and expected in last_line(err), (est, err)
        assert out == "" and not (tmp_path / est.stem / "summary.json").exists()
    # one timestamp with two poses: warned (evo reads such files as they are; real EuRoC files have them)
    code, out, err = run_main("amb3r.cli.eval", "mode=ate", f"est={dup}", f"gt={gt}",
                              f"hydra.run.dir={tmp_path / 'dup'}", monkeypatch=monkeypatch, capsys=capsys)
    assert code == 0 and "carry different poses" in err and '"ate_rmse"' in out


def test_vo_skips_and_reports_corrupt_frames(seq, tmp_path, monkeypatch, capsys):
    import json
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(seq, copy)
    (copy / "rgb" / "000002.png").write_bytes(b"not a png at all")
    (copy / "rgb" / "000004.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    code, _, err = run_main("amb3r.cli.vo", *_vo(copy, tmp_path / "o"), monkeypatch=monkeypatch,
                            capsys=capsys)
    assert code == 0, err[-800:]
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["num_frames"] == 4 and summary["num_skipped"] == 2
    assert [s["name"] for s in summary["skipped"]] == ["000002.png", "000004.png"]


@pytest.mark.parametrize("rows", ["no_overlap", "two_poses"])
def test_vo_says_why_there_is_no_ate(rows, seq, tmp_path, monkeypatch, capsys):
    """Class 8: a ground truth with no overlapping timestamps, or only 2 poses: outputs written, ATE null
    with the reason in summary.json and a warning, exit 0."""
    import json

    gt = tmp_path / "gt.txt"
    own = [ln for ln in (seq / "groundtruth.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    gt.write_text("".join(f"{1000 + t}.0 {t} 0 0 0 0 0 1\n" for t in range(6)) if rows == "no_overlap"
                  else "\n".join(own[:2]) + "\n")
    code, _, err = run_main("amb3r.cli.vo", *_vo(seq, tmp_path / "o", f"gt={gt}"), monkeypatch=monkeypatch,
                            capsys=capsys)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert code == 0 and summary["ate_rmse_all"] is None and summary["ate_unavailable"], summary
    assert "ATE could not be computed" in err and (tmp_path / "o" / "trajectory.txt").is_file()


GEN_ROWS = [
    (["mode=shards", "scenes=0"], "error: scenes=0 is not allowed"),
    (["mode=shards", "chunk=0"], "error: chunk=0 is not allowed"),
    (["mode=shards", "scene_types=[cave]"], "error: scene_types=['cave'] is not allowed"),
    (["mode=shards", "scene_types=[object,object]"], "error: scene_types=['object', 'object'] is not"),
    (["image_format=bmp"], "error: image_format='bmp' is not allowed"),
    (["frames=0"], "error: frames=0 is not allowed"),
    (["width=0"], "error: width=0 is not allowed"),
    (["bogus=1"], "error: unknown argument(s) ['bogus']"),
]


@pytest.mark.parametrize("extra,expected", GEN_ROWS, ids=[r[0][-1] for r in GEN_ROWS])
def test_generator_refuses_impossible_settings(extra, expected, tmp_path, monkeypatch, capsys):
    code, _, err = run_main("data_prep.synthetic.__main__", f"out={tmp_path / 'g'}", *extra,
                            monkeypatch=monkeypatch, capsys=capsys)
    assert code == 2 and last_line(err).startswith(expected), err
    assert not (tmp_path / "g").exists()


def test_generator_never_overwrites_other_data(seq, tmp_path, monkeypatch, capsys):
    before = sorted(p.name for p in seq.iterdir())
    code, _, err = run_main("data_prep.synthetic.__main__", f"out={seq}", "frames=3", monkeypatch=monkeypatch,
                            capsys=capsys)
    assert code == 2 and "holds other data" in last_line(err)
    assert sorted(p.name for p in seq.iterdir()) == before
    out = tmp_path / "g"
    assert run_main("data_prep.synthetic.__main__", f"out={out}", "frames=2", "width=16", "height=12",
                    monkeypatch=monkeypatch, capsys=capsys)[0] == 0
    # the same settings again: allowed (rewrites the same files); other settings: refused, naming them
    assert run_main("data_prep.synthetic.__main__", f"out={out}", "frames=2", "width=16", "height=12",
                    monkeypatch=monkeypatch, capsys=capsys)[0] == 0
    code, _, err = run_main("data_prep.synthetic.__main__", f"out={out}", "frames=3", "width=16", "height=12",
                            monkeypatch=monkeypatch, capsys=capsys)
    assert code == 2 and "other settings (frames differ" in last_line(err), err


def test_generator_help_lists_options_and_defaults(monkeypatch, capsys):
    code, out, _ = run_main("data_prep.synthetic.__main__", "--help", monkeypatch=monkeypatch, capsys=capsys)
    assert code == 0 and "scenes_per_shard = 8" in out and "image_format     = 'jpg'" in out


# the real process boundary, once per console script: status 2, the last stderr line, no traceback
PROCESS_ROWS = [
    ("amb3r.cli.vo", ["input=/nonexistent/x", "model=oracle"], "error:"),
    ("amb3r.cli.eval", ["mode=ate", "est=/nonexistent", "gt=/nonexistent"], "error:"),
]


@pytest.mark.parametrize("module,args,expected", PROCESS_ROWS, ids=[r[0] for r in PROCESS_ROWS])
def test_process_boundary(module, args, expected, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "src"), str(REPO)]))
    env.pop("HYDRA_FULL_ERROR", None)
    extra = [] if module.startswith("data_prep") else [f"hydra.run.dir={tmp_path / 'o'}"]
    proc = subprocess.run([sys.executable, "-m", module, *args, *extra], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120, env=env)
    assert proc.returncode == 2 and last_line(proc.stderr).startswith(expected), proc.stderr[-800:]
    assert "Traceback" not in proc.stderr


def test_help_of_every_entry_point(monkeypatch, capsys):
    for module, must in [("amb3r.cli.vo", "map_every: 8"), ("amb3r.cli.sfm", "max_cluster_size: 8"),
                         ("amb3r.cli.reconstruct", "max_frames: 64"), ("amb3r.cli.eval", "max_diff: 0.01"),
                         ("amb3r.cli.train", "trainer: cpu, ddp")]:
        code, out, _ = run_main(module, "--help", monkeypatch=monkeypatch, capsys=capsys)
        assert code == 0 and must in out, (module, out[:400])
        if module != "amb3r.cli.train":  # recipes show their own groups only
            assert "experiment:" not in out and "callbacks:" not in out, module




def test_nan_weights_are_one_line(tmp_path):
    import torch
    from safetensors.torch import save_file

    from amb3r.cli._common import explain
    from amb3r.errors import CheckpointError
    from amb3r.io.checkpoints import read_state_dict

    for path in (tmp_path / "w.safetensors", tmp_path / "w.pt"):
        sd = {"a.weight": torch.ones(3), "b.weight": torch.tensor([1.0, float("nan")])}
        save_file(sd, str(path)) if path.suffix == ".safetensors" else torch.save(sd, path)
        with pytest.raises(CheckpointError) as exc:
            read_state_dict(path)
        line = explain(exc.value)
        assert line is not None and "NaN or inf weights (b.weight)" in line and "\n" not in line


@pytest.mark.parametrize("module", ["amb3r.cli.reconstruct", "amb3r.cli.vo", "amb3r.cli.sfm"])
@pytest.mark.parametrize("model", ["model=amb3r", None], ids=["amb3r", "default"])
def test_full_size_model_without_weights_says_how_to_get_them(module, model, seq, tmp_path, monkeypatch,
                                                              capsys):
    """Every recipe's default model is AMB3R: without weights each says how to get them."""
    args = [f"input={seq}", f"hydra.run.dir={tmp_path / 'o'}", *([model] if model else [])]
    code, _, err = run_main(module, *args, monkeypatch=monkeypatch, capsys=capsys)
    assert code == 2 and last_line(err).startswith("error: the model has no weights: pass model.checkpoint=")


def _raw_tum(seq: Path, root: Path) -> Path:
    import shutil

    raw = root / "raw"
    shutil.copytree(seq, raw / "seq_a")
    return raw / "seq_a"


def test_converter_skips_a_nan_pose_frame_and_counts_it(seq, tmp_path, monkeypatch, capsys):
    """Class 7: one NaN pose skips that frame only; every skip is counted by reason in the JSON."""
    import json

    copy = _raw_tum(seq, tmp_path)
    gt = (copy / "groundtruth.txt").read_text().splitlines()
    rows = [i for i, ln in enumerate(gt) if ln.strip() and not ln.startswith("#")]
    f = gt[rows[2]].split()
    gt[rows[2]] = " ".join([f[0], "nan", *f[2:]])
    (copy / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    (copy / "depth" / "000004.png").unlink()
    code, out, err = run_main("data_prep.tum", f"src={copy.parent}", f"out={tmp_path / 'shards'}", "chunk=4",
                              "workers=1", monkeypatch=monkeypatch, capsys=capsys)
    assert code == 0, err[-800:]
    summary = json.loads(last_line(out))
    assert summary["frames_written"] == 4 and summary["frames_skipped"] == 2
    assert summary["skip_reasons"] == {"bad_pose": 1, "missing_file": 1}


def test_converter_fails_when_nothing_converted(seq, tmp_path, monkeypatch, capsys):
    """Class 7: the only scene yields no frame -> exit 2 with the counts, not a success."""
    copy = _raw_tum(seq, tmp_path)
    for p in (copy / "depth").iterdir():
        p.unlink()
    code, out, err = run_main("data_prep.tum", f"src={copy.parent}", f"out={tmp_path / 'shards'}",
                              "workers=1", monkeypatch=monkeypatch, capsys=capsys)
    line = last_line(err)
    assert code == 2 and line.startswith("error: nothing converted:"), err[-800:]
    assert "'missing_file': 6" in line and "Traceback" not in err


def test_shard_generator_never_mixes_settings(tmp_path, monkeypatch, capsys):
    """Class 6: re-running the shard generator into its folder with other settings is refused (it would keep
    the old shards beside new ones); the same settings resume."""
    out = tmp_path / "shards"
    base = [f"out={out}", "mode=shards", "scenes=1", "frames=4", "chunk=2", "width=16", "height=12",
            "image_format=png"]
    assert run_main("data_prep.synthetic.__main__", *base, monkeypatch=monkeypatch, capsys=capsys)[0] == 0
    before = sorted(p.name for p in out.iterdir())
    assert run_main("data_prep.synthetic.__main__", *base, monkeypatch=monkeypatch, capsys=capsys)[0] == 0
    code, _, err = run_main("data_prep.synthetic.__main__", *base, "chunk=4", monkeypatch=monkeypatch,
                            capsys=capsys)
    assert code == 2 and "other settings (chunk differ" in last_line(err), err
    assert sorted(p.name for p in out.iterdir()) == before


def test_sfm_skips_a_one_pixel_image_among_good_ones(seq, tmp_path, monkeypatch, capsys):
    """Class 8: one 1x1 image among good ones is skipped and reported (the rule of every recipe)."""
    import json
    import shutil

    import cv2
    import numpy as np

    copy = tmp_path / "copy"
    shutil.copytree(seq, copy)
    cv2.imwrite(str(copy / "rgb" / "dot.png"), np.zeros((1, 1, 3), np.uint8))
    with (copy / "rgb.txt").open("a") as f:
        f.write("0.550000 rgb/dot.png\n")
    code, _, err = run_main("amb3r.cli.sfm", *_vo(copy, tmp_path / "o"), monkeypatch=monkeypatch,
                            capsys=capsys)
    assert code == 0, err[-800:]
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    skipped = summary["skipped"]
    assert [s["name"] for s in skipped] == ["dot.png"] and "1x1 pixels" in skipped[0]["reason"], skipped
    assert summary["num_registered"] == 6
