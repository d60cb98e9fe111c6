"""Robot drivers of a real cell behind one contract (docs/drivers.md).

:mod:`.contract` is the ros2_control-shaped interface every kind implements (configure /
activate / read / write / hold / set_process / deactivate, each marked real-time or not, errors
as values); :mod:`.runner` serves any driver on the Zenoh robot keys with the setpoint limit
check in front and the driver's id, sequence and clock on every state; :mod:`.physics` is the
cell robot simulated by MuJoCo under a joint position servo, :mod:`.ur` a Universal Robots arm
over ur_rtde; :mod:`.settings` their config tables; :mod:`.process_log` where on the path each
process switch acted. The ``sim`` stand-in is :mod:`skillcell.service.sim.robot`.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "contract": ["Command", "DriverFault", "DriverInfo", "JointMeasurement", "RobotDriver"],
        "runner": ["DriverReport", "DriverRunner", "RunnerOptions", "serve_driver"],
        "physics": ["PhysicsDriver"],
        "ur": ["URDriver"],
        "settings": ["PhysicsSettings", "URSettings"],
        "process_log": ["ProcessLog", "switching_errors"],
    },
)
