"""Stand-ins for the hardware of a cell, apart from what runs in a real one.

:mod:`.robot` is a robot driver (``skillcell sim-robot``: follows the setpoints, reports joint
states, flags every limit violation with ``skillcell.robot.limit_check``), :mod:`.tracker` an
optical tracker that replays demonstrations and drives the recording (``skillcell
sim-tracker``), and :mod:`.showcase` the one-command demo that runs the service with both
(``skillcell demo``); :mod:`.process_log` is the robot's tool I/O (where on the path each
process switch acted), :mod:`.intended` a synthetic task's intended path as a skill. Nothing in
the service's core imports them.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "showcase": ["ShowcaseError", "ShowcaseOptions", "ShowcaseSummary", "run_showcase"],
        "intended": ["intended_skill"],
        "process_log": ["ProcessLog", "switching_errors"],
        "robot": ["SimRobotCore", "SimRobotReport", "run_sim_robot"],
        "tracker": ["DemoOutcome", "tracker_samples"],
    },
)
