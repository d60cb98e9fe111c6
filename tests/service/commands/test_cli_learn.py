import json

import numpy as np
import pytest

from harness.demo_sets import short_task
from skillcell.learning.corpus import generate_set
from skillcell.learning.demonstration import Demonstration
from skillcell.service.cli import main
from skillcell.service.files.demo_csv import save_demo_file

N_SAMPLES = 600


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    for d in short_task("peening", n_demos=4, seed=5, n_samples=N_SAMPLES):
        save_demo_file(
            Demonstration(d.times, d.positions, d.orientations), folder / f"{d.name}.csv"
        )
    return folder


def test_learn_writes_an_npz_skill(demo_folder, tmp_path, capsys):
    out = tmp_path / "skill.npz"
    plot = tmp_path / "skill.png"
    status = main(
        [
            "learn",
            str(demo_folder),
            "--out",
            str(out),
            "--task-preset",
            "peening",
            "--json",
            "--plot",
            str(plot),
        ]
    )
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_demos"] == 4 and len(summary["crf_cr"]) == 4
    with np.load(out) as data:
        n = data["t"].shape[0]
        assert data["position"].shape == (n, 3) and data["orientation"].shape == (n, 4)
        assert data["keypoint_t"].shape == (summary["n_keypoints"],)
        assert data["keypoint_position"].shape == (summary["n_keypoints"], 3)
        np.testing.assert_allclose(100 * data["crf_cr"], summary["crf_cr"])
    assert plot.stat().st_size > 10_000


def test_learn_writes_json_too(demo_folder, tmp_path, capsys):
    out = tmp_path / "skill.json"
    assert (
        main(["learn", str(demo_folder), "--out", str(out), "--task-preset", "peening", "--no-hmm"])
        == 0
    )
    data = json.loads(out.read_text())
    assert len(data["t"]) == len(data["position"]) and data["report"]["hmm_cr"] is None
    assert "CRF CR" in capsys.readouterr().out


def write(path, text):
    path.write_text(text)
    return path


def good_rows(n=30, start=0.0):
    return "".join(f"{start + i * 0.01:.2f},{i * 0.001},0,0\n" for i in range(n))


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("t,x,y\n" + "0,0,0\n" * 30, "line 1"),
        ("t,x,y,z\n" + good_rows(10) + "0.10,nan,0,0\n" + good_rows(20, 0.11), "line 12"),
        ("t,x,y,z\n" + good_rows(5) + "0.05,abc,0,0\n" + good_rows(25, 0.06), "line 7"),
        ("t,x,y,z\n" + good_rows(5), "5 data rows"),
        ("t,x,y,z\n" + good_rows(10) + "0.05,0,0,0\n" + good_rows(20, 0.2), "line 12"),
        ("t,x,y,z\n" + good_rows(10) + "0.10,0,0\n", "line 12"),
        ("t,x,y,z,qx,qy\n" + "0,0,0,0,0,0\n" * 30, "qx,qy,qz,qw"),
    ],
    ids=[
        "missing-column",
        "nan",
        "non-numeric",
        "too-few-rows",
        "time-goes-back",
        "short-row",
        "half-quaternion",
    ],
)
def test_bad_csv_exits_2_naming_the_file_and_line(tmp_path, capsys, content, expected):
    write(tmp_path / "a.csv", "t,x,y,z\n" + good_rows())
    write(tmp_path / "b.csv", "t,x,y,z\n" + good_rows())
    write(tmp_path / "bad.csv", content)
    status = main(["learn", str(tmp_path), "--out", str(tmp_path / "s.npz")])
    assert status == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and expected in err
    assert not (tmp_path / "s.npz").exists()


def test_fewer_than_three_demos_exits_2(tmp_path, capsys):
    write(tmp_path / "a.csv", "t,x,y,z\n" + good_rows())
    write(tmp_path / "b.csv", "t,x,y,z\n" + good_rows())
    assert main(["learn", str(tmp_path), "--out", str(tmp_path / "s.npz")]) == 2
    assert "at least 3" in capsys.readouterr().err


def test_bad_output_suffix_and_missing_folder_exit_2(tmp_path, capsys):
    assert main(["learn", str(tmp_path), "--out", str(tmp_path / "s.txt")]) == 2
    assert main(["learn", str(tmp_path / "nope"), "--out", str(tmp_path / "s.npz")]) == 2
    err = capsys.readouterr().err
    assert ".npz or .json" in err and "not a folder" in err


def test_learn_without_a_preset_names_a_foreign_demo_and_plots(tmp_path, capsys):
    planted = generate_set("curve", 1)  # 9 demos, number 5 another family's shape
    folder = tmp_path / "demos"
    folder.mkdir()
    for demo in planted.demos:
        save_demo_file(demo, folder / f"{demo.name}.csv")
    out, plot = tmp_path / "skill.json", tmp_path / "skill.png"
    argv = ["learn", str(folder), "--out", str(out), "--no-hmm", "--plot", str(plot)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    outlier = planted.demos[planted.outlier].name
    assert f"excluded {outlier}.csv" in printed and "medoid" in printed
    assert plot.stat().st_size > 10_000
    report = json.loads(out.read_text())["report"]
    assert [e["index"] for e in report["excluded_demos"]] == [planted.outlier]
    used = [i for i in range(len(planted.demos)) if i != planted.outlier]
    assert report["used_demos"] == used
    assert report["n_clusters"] in (4, 8, 16, 32)  # chosen from the data
    assert len(report["crf_cr"]) == len(used)
    assert report["reference_demo_name"] in report["used_demo_names"]
