"""How the service's processes run: CPU scheduling, child lifetimes, the paced loop.

:mod:`.scheduling` (real-time control, idle learning, reserved CPUs), :mod:`.lifetime` (a
child ends when its service dies), :mod:`.paced_loop` (a fixed-rate loop on a monotonic clock).
"""
