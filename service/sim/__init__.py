"""Stand-ins for the hardware of a cell, apart from what runs in a real one.

:mod:`.robot` is the ``sim`` robot-driver kind (``skillcell sim-robot``, ``skillcell driver
sim``: a kinematic robot behind the driver contract of :mod:`skillcell.service.drivers`, whose
runner flags every limit violation), :mod:`.tracker` an optical tracker that replays
demonstrations and drives the recording (``skillcell sim-tracker``), and :mod:`.showcase` the
one-command demo that runs the service with a tracker and a driver of any kind (``skillcell
demo``); :mod:`.intended` is a synthetic task's intended path as a skill. Nothing in the
service's core imports them.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "showcase": ["ShowcaseError", "ShowcaseOptions", "ShowcaseSummary", "run_showcase"],
        "intended": ["intended_skill"],
        "robot": ["SimDriver"],
        "tracker": ["DemoOutcome", "tracker_samples"],
    },
)
