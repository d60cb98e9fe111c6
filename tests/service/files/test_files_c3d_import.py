"""C3D recordings as demonstrations, on files written by ezc3d's own writer.

The files carry what Vicon Nexus and Qualisys QTM exports carry: ``POINT:UNITS`` (mm),
``POINT:X_SCREEN`` / ``Y_SCREEN`` (``+X`` / ``+Z``; Motive's Y-up ``+X`` / ``+Y``), Vicon's
``Subject:Marker`` labels with ``SUBJECTS``, a trimmed trial's first frame, ``MANUFACTURER``,
and ``EVENT:LABELS`` / ``CONTEXTS`` / ``TIMES`` (minutes, seconds) / ``USED``. Then the reader
reads them back (ezc3d), our import turns them into demos through the recorder's checks, and
the stored samples are compared with the poses the markers were made from.
"""

from __future__ import annotations

import json
from pathlib import Path

import ezc3d
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harness.demo_sets import short_task
from skillcell.service.cli import main
from skillcell.service.files.c3d_import import C3dImportError, C3dSelection, import_file
from skillcell.service.node.config import RecorderSection
from skillcell.service.storage.store import Store

LIMITS = RecorderSection()
RATE = 100.0
FIRST_FRAME = 99  # a trimmed Vicon trial: its data start at frame 100
# A marker pattern in the body frame (metres): centroid at the origin, the first marker on +x,
# the first two in the xy plane with their cross product on +z: the frame the import builds.
PATTERN = np.array([[0.05, 0.0, 0.0], [-0.02, 0.04, 0.0], [-0.02, -0.03, 0.01]])
PATTERN = np.vstack([PATTERN, -PATTERN.sum(axis=0)])
NAMES = ("W1", "W2", "W3", "W4")


def write_c3d(
    path: Path,
    labels: list[str],
    points_m: np.ndarray,
    *,
    units: str = "mm",
    screen: tuple[str, str] | None = ("+X", "+Z"),
    events: list[tuple[str, str, float]] = (),
    first_frame: int = FIRST_FRAME,
    company: str = "Vicon",
) -> None:
    """``points_m``: (n_frames, n_markers, 3) in metres, Z up (NaN: not seen)."""
    scale = {"mm": 1000.0, "m": 1.0, "in": 1 / 0.0254}[units]
    c3d = ezc3d.c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [RATE]
    point["LABELS"]["value"] = tuple(labels)
    point["UNITS"]["value"] = [units]
    if screen is not None:
        c3d.add_parameter("POINT", "X_SCREEN", [screen[0]])
        c3d.add_parameter("POINT", "Y_SCREEN", [screen[1]])
    data = np.ones((4, len(labels), points_m.shape[0]))
    data[:3] = np.moveaxis(points_m * scale, 0, 2).transpose(1, 0, 2)
    c3d["data"]["points"] = data
    c3d["header"]["points"]["first_frame"] = first_frame
    c3d.add_parameter("MANUFACTURER", "COMPANY", [company])
    last = first_frame + points_m.shape[0]
    # Vicon's 1-based frame span (ezc3d's writer reads it when the company is Vicon).
    c3d.add_parameter("TRIAL", "ACTUAL_START_FIELD", [first_frame + 1, 0])
    c3d.add_parameter("TRIAL", "ACTUAL_END_FIELD", [last, 0])
    if ":" in labels[0]:
        subject = labels[0].split(":")[0]
        c3d.add_parameter("SUBJECTS", "NAMES", [subject])
        c3d.add_parameter("SUBJECTS", "LABEL_PREFIXES", [subject + ":"])
    if events:
        times = np.array([[t // 60 for *_, t in events], [t % 60 for *_, t in events]])
        c3d.add_parameter("EVENT", "USED", [len(events)])
        c3d.add_parameter("EVENT", "LABELS", [label for label, _, _ in events])
        c3d.add_parameter("EVENT", "CONTEXTS", [context for _, context, _ in events])
        c3d.add_parameter("EVENT", "TIMES", times)
    c3d.write(str(path))


def body_markers(positions: np.ndarray, orientations: np.ndarray) -> np.ndarray:
    """The pattern's markers where the body is: (n, 4, 3)."""
    rotations = Rotation.from_quat(orientations).as_matrix()
    return np.einsum("nij,mj->nmi", rotations, PATTERN) + positions[:, None, :]


@pytest.fixture
def store(tmp_path: Path):
    s = Store(tmp_path / "store.sqlite")
    yield s
    s.close()


@pytest.fixture(scope="module")
def vicon_trial(tmp_path_factory) -> tuple[Path, list, list[tuple[float, float]]]:
    """Two demonstrations back to back in one trial, Start/Stop events around each."""
    demos = short_task("peening", n_demos=2, seed=2, n_samples=150)
    pieces, events, spans = [], [], []
    frame = FIRST_FRAME
    for demo in demos:
        pieces.append(body_markers(demo.positions, demo.orientations))
        start, stop = frame / RATE, (frame + demo.n_steps - 1) / RATE
        events += [("Start", "General", start), ("Stop", "General", stop)]
        spans.append((start, stop))
        rest = np.repeat(pieces[-1][-1:], 50, axis=0)  # the body lies still between demos
        pieces.append(rest)
        frame += demo.n_steps + len(rest)
    events.append(("Foot Strike", "Left", 0.5 + FIRST_FRAME / RATE))  # an event of no interest
    path = tmp_path_factory.mktemp("c3d") / "vicon.c3d"
    write_c3d(path, [f"Wand:{n}" for n in NAMES], np.concatenate(pieces), events=events)
    return path, demos, spans


def test_a_rigid_body_splits_by_the_files_events(vicon_trial, store):
    path, demos, spans = vicon_trial
    imported = import_file(
        store, path, LIMITS, C3dSelection(NAMES, events=("Start", "Stop")), skill="peen"
    )
    assert [d.n_samples for d in imported] == [d.n_steps for d in demos]
    for record, demo, (start, stop) in zip(imported, demos, spans, strict=True):
        samples = store.demo_samples(record.demo_id)
        # The file's time base: frame 100 of the trial at 0.99 s, the events' times.
        np.testing.assert_allclose(samples[[0, -1], 0], [start, stop], atol=1e-9)
        np.testing.assert_allclose(samples[:, 1:4], demo.positions, atol=2e-6)  # float32 mm
        dots = np.abs(np.sum(samples[:, 4:8] * demo.orientations, axis=1))
        assert (1 - dots).max() < 1e-8
        summary = store.get_demo(record.demo_id)
        assert summary.skill == "peen" and summary.state == "complete"
        assert "vicon.c3d (mm, axes x,y,z from POINT:X_SCREEN +X, Y_SCREEN +Z)" in summary.note


def test_one_marker_of_a_motive_y_up_file_in_metres_by_ranges(tmp_path, store):
    (demo,) = short_task("peening", n_demos=1, seed=4, n_samples=120)
    motive = demo.positions[:, [0, 2, 1]] * [1, 1, -1]  # Z up → Motive's Y up: (x, z, -y)
    path = tmp_path / "motive.c3d"
    write_c3d(path, ["tip"], motive[:, None, :], units="m", screen=("+X", "+Y"), first_frame=0,
              company="NaturalPoint")  # fmt: skip
    ranges = ((0.0, 0.5), (0.6, 1.19))
    first, second = import_file(
        store, path, LIMITS, C3dSelection(("tip",), ranges=ranges), skill="peen", tool="pen"
    )
    assert (first.n_samples, second.n_samples) == (51, 60) and first.tool == "pen"
    samples = np.concatenate([store.demo_samples(d.demo_id) for d in (first, second)])
    kept = np.r_[0:51, 60:120]
    np.testing.assert_allclose(samples[:, 1:4], demo.positions[kept], atol=1e-6)
    assert np.isnan(samples[:, 4:8]).all()  # one marker: no orientation, none made up


def test_the_command_imports_a_c3d_file(vicon_trial, tmp_path, capsys):
    path, demos, _ = vicon_trial
    argv = ["import", str(path), "--marker", "W1,W2,W3,W4", "--events", "Start,Stop",
            "--skill", "peen", "--data", str(tmp_path / "data"), "--json"]  # fmt: skip
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert [d["n_samples"] for d in out] == [d.n_steps for d in demos]
    assert main([*argv[:2], "--marker", "W1", "--topic", "x", "--data", str(tmp_path)]) == 2
    assert main(["import", str(path), "--marker", "W9", "--skill", "s", "--data", str(tmp_path)])
    assert "no marker 'W9'" in capsys.readouterr().err


@pytest.fixture(scope="module")
def still_body():
    (demo,) = short_task("peening", n_demos=1, seed=6, n_samples=100)
    return body_markers(demo.positions, demo.orientations)


def _refused(store: Store, path: Path, selection: C3dSelection, match: str) -> None:
    with pytest.raises(C3dImportError, match=match):
        import_file(store, path, LIMITS, selection, skill="peen")
    assert store.list_demos() == []  # nothing of the file stored


def test_a_marker_gap_inside_a_demonstration_is_refused(tmp_path, store, still_body):
    markers = still_body.copy()
    markers[40:46, 2] = np.nan  # W3 occluded for six frames
    path = tmp_path / "gap.c3d"
    write_c3d(path, list(NAMES), markers, first_frame=0)
    _refused(store, path, C3dSelection(NAMES), r"W3 missing at 0\.400-0\.450 s \(6 frames\)")
    # The same file imports when the range leaves the gap out.
    (ok,) = import_file(store, path, LIMITS, C3dSelection(NAMES, ranges=((0.5, 0.99),)),
                        skill="peen")  # fmt: skip
    assert ok.n_samples == 50


def test_bad_files_are_refused_with_the_reason(tmp_path, store, still_body):
    inches = tmp_path / "inches.c3d"
    write_c3d(inches, list(NAMES), still_body, units="in")
    _refused(store, inches, C3dSelection(NAMES), r"POINT:UNITS is 'in'")
    # Millimetre numbers in a file that says metres: the recorder's own check names the units.
    wrong = tmp_path / "wrong_units.c3d"
    write_c3d(wrong, list(NAMES), still_body * 1000, units="m")
    _refused(store, wrong, C3dSelection(NAMES), r"position beyond 100 m \(wrong units\?\)")
    swapped = still_body.copy()
    swapped[60:, [0, 1]] = swapped[60:, [1, 0]]  # two labels swapped from frame 60 on
    bad_body = tmp_path / "swapped.c3d"
    write_c3d(bad_body, list(NAMES), swapped)
    _refused(store, bad_body, C3dSelection(NAMES), r"do not move as one rigid body")
    plain = tmp_path / "plain.c3d"
    write_c3d(plain, list(NAMES), still_body)
    _refused(store, plain, C3dSelection(("W1", "W2")), "two markers give no orientation")
    _refused(store, plain, C3dSelection(("W1", "Wx", "W3")), r"no marker 'Wx'.*W1, W2, W3, W4")
    _refused(store, plain, C3dSelection(NAMES, events=("Start",)), "no event Start.*events: none")
    junk = tmp_path / "junk.c3d"
    junk.write_bytes(b"not a c3d file" * 10)
    _refused(store, junk, C3dSelection(NAMES), "not a readable C3D file")


def test_a_qualisys_export_splits_at_each_event_of_one_label(tmp_path, store):
    (demo,) = short_task("peening", n_demos=1, seed=7, n_samples=300)
    markers = body_markers(demo.positions, demo.orientations)
    path = tmp_path / "qtm.c3d"
    events = [("Demo", "General", t) for t in (0.0, 1.0, 2.2)]  # QTM's trial-relative events
    write_c3d(path, list(NAMES), markers, events=events, first_frame=0, company="Qualisys")
    imported = import_file(store, path, LIMITS, C3dSelection(NAMES, events=("Demo",)),
                           skill="peen")  # fmt: skip
    # Each event runs up to the frame of the next one, the last to the end of the file.
    assert [d.n_samples for d in imported] == [100, 120, 80]
    last = store.demo_samples(imported[-1].demo_id)
    np.testing.assert_allclose(last[:, 1:4], demo.positions[220:], atol=2e-6)
