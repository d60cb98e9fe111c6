"""What one component holds, another is refused with the holder named (``InUse``); what a
client sees of the data folder (``Config.shown_data_dir``, ``Config.hide_paths``)."""

from __future__ import annotations

import pytest

from skillcell.service.node.config import from_dict
from skillcell.service.node.context import InUse


def test_holds_are_counted_and_name_their_holders():
    held = InUse()
    paint, wave = "the running learn of skill paint", "the running learn of skill wave"
    held.hold(3, paint)
    held.hold(3, wave)
    held.hold(("paint", 1))  # a holder without a name
    assert 3 in held and ("paint", 1) in held and 4 not in held
    assert held.holders(3) == [paint, wave]
    assert held.holders(("paint", 1)) == []
    held.release(3, paint)
    assert held.holders(3) == [wave]
    held.release(3, wave)
    held.release(("paint", 1))
    assert 3 not in held and ("paint", 1) not in held


@pytest.mark.parametrize(
    ("configured", "shown"),
    [(".skillcell", ".skillcell"), ("cell/data", "cell/data"), ("/srv/skillcell", "<data>"),
     ("~/skillcell", "<data>")],
)  # fmt: skip
def test_the_data_folder_is_shown_as_configured_when_relative_else_as_data(configured, shown):
    config = from_dict({"service": {"data_dir": configured}})
    assert config.shown_data_dir == shown
    inside = config.data_dir / "recordings" / "x.mcap"
    for form in (inside.resolve(), inside.absolute(), inside):
        hidden = config.hide_paths(f"cannot write {form}: disk full")
        assert hidden == "cannot write <data>/recordings/x.mcap: disk full", (form, hidden)
