"""Real trackers: the motion-capture bridge (``skillcell tracker``) and the service's view of it.

:mod:`.frames` (pure: a system's axes and units onto the tracker frame), :mod:`.settings`
(the ``[tracker]`` section), :mod:`.stats` (rate, lost frames), :mod:`.bridge` (motioncapture to
Zenoh), :mod:`.monitor` (the service component that shows the bridges in ``skillcell status``).
"""
