from __future__ import annotations

import argparse
import json

import pytest

from gcr.data.cli import add_dataset_commands
from gcr.data.hdf5 import Dataset, DatasetWriter
from gcr.data.video import write_video
from gcr.errors import GcrError


def run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="gcr")
    add_dataset_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["dataset", *argv])
    return args.func(args)


@pytest.fixture
def dataset(tmp_path, episodes):
    path = tmp_path / "d.hdf5"
    with DatasetWriter(path, "push") as w:
        for e in episodes:
            w.add(e)
    return path


def test_info_table_json_markdown(dataset, capsys):
    assert run("info", str(dataset)) == 0
    out = capsys.readouterr().out
    assert "Episodes" in out and "Success rate" in out and "front 24x32" in out
    assert run("info", str(dataset), "--json") == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 3 and info["kinds"]["video"] == 1
    assert run("info", str(dataset), "--markdown") == 0
    assert "| Total steps | 19 |" in capsys.readouterr().out


@pytest.mark.parametrize("columns", ["60", "80"])
def test_info_table_prints_the_path_whole(columns, tmp_path, episodes, monkeypatch, capsys):
    """Piped (rich assumes 80 columns) or in a narrow terminal, the file's path is never cut."""
    path = tmp_path / "a_dataset_name_long_enough_to_overflow_the_terminal_pick_cube_expert_5.hdf5"
    with DatasetWriter(path, "push") as w:
        w.add(episodes[0])
    monkeypatch.setenv("COLUMNS", columns)
    assert run("info", str(path)) == 0
    out = capsys.readouterr().out
    assert str(path) in out and "…" not in out
    assert "Success rate" in out and "Episodes" in out


def test_export_video(dataset, tmp_path, capsys):
    out = tmp_path / "vids"
    assert run("export-video", str(dataset), "--out", str(out), "--episodes", "0,2", "--no-contact-sheet") == 0
    assert sorted(p.name for p in out.iterdir()) == ["demo_0_success.mp4", "demo_2_success.mp4"]
    assert "Wrote 2 videos" in capsys.readouterr().out
    assert run("export-video", str(dataset), "--episodes", "1-2") == 0  # default --out: next to the file
    assert sorted(p.name for p in (tmp_path / "d_videos").iterdir()) == [
        "contact_sheet.png",
        "demo_1_failed.mp4",
        "demo_2_success.mp4",
    ]
    with pytest.raises(GcrError, match="already exist.*--overwrite"):
        run("export-video", str(dataset), "--episodes", "1")
    assert run("export-video", str(dataset), "--episodes", "1", "--overwrite") == 0
    with pytest.raises(SystemExit):
        run("export-video", str(dataset), "--episodes", "one")


def test_import_videos(tmp_path, capsys, moving_square):
    src = tmp_path / "clips"
    src.mkdir()
    for i in range(2):
        write_video(src / f"c{i}.mp4", moving_square(6, 30, 40, seed=i), fps=10)
    (src / "labels.csv").write_text("file,success,embodiment\nc1.mp4,no,\n")
    out = tmp_path / "c.hdf5"
    assert (
        run(
            "import-videos",
            str(src),
            "--task",
            "push",
            "--out",
            str(out),
            "--size",
            "12x16",
            "--success",
            "--embodiment",
            "human",
        )
        == 0
    )
    assert "Imported 2 videos" in capsys.readouterr().out
    with Dataset(out) as ds:
        assert [(v.success, v.embodiment) for v in ds] == [(True, "human"), (False, "human")]
        assert ds[0].frames("front").shape == (6, 12, 16, 3)
    with pytest.raises(GcrError, match="c.hdf5 already exists.*--overwrite"):
        run("import-videos", str(src), "--task", "push", "--out", str(out), "--success")
    with pytest.raises(SystemExit):  # --success and --failed contradict each other
        run("import-videos", str(src), "--task", "push", "--out", str(out), "--success", "--failed")


def test_errors_propagate_as_gcr_error(tmp_path):
    with pytest.raises(GcrError, match="missing.hdf5: no such file"):
        run("info", str(tmp_path / "missing.hdf5"))


def test_help_explains_itself(capsys):
    with pytest.raises(SystemExit):
        run("import-videos", "--help")
    text = capsys.readouterr().out
    assert "labels.csv" in text and "example" in text and "--skip-bad" in text
    assert run() == 2  # bare `gcr dataset` prints its help
    assert "export-video" in capsys.readouterr().out
