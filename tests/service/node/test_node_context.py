"""What one component holds, another is refused with the holder named (ServiceContext.InUse)."""

from __future__ import annotations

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
