"""The recording driver every tracker shares (sim-tracker's and the real bridge's)."""

from __future__ import annotations

from harness.demo_sets import short_task
from harness.running import Running
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.tracker_feed import RecordingControl, declare_pose_publisher
from skillcell.service.sim import tracker as sim_tracker


def test_sim_tracker_records_through_the_shared_driver(running: Running):
    demos = short_task("peening", n_demos=2, seed=1, n_samples=50)
    outcomes = sim_tracker.run(running.client, demos, skill="wave", tool="pen", speed=5.0)
    assert [o.stop.state for o in outcomes] == [pb.COMPLETE, pb.COMPLETE]
    # STOP named the last sample: the service waited for it, none was cut off.
    assert [o.stop.demo.n_samples for o in outcomes] == [d.n_steps for d in demos]


def test_discard_leaves_no_demonstration(running: Running):
    control = RecordingControl(running.client, "wave", "pen")
    publisher = declare_pose_publisher(running.client, "pen")
    try:
        control.start()
        assert control.recording
        for i in range(5):
            sample = pb.TrackerSample(time=0.01 * i, tool="pen")
            sample.position.z = 0.5
            publisher.put(sample.SerializeToString())
            control.note_published(sample.time)
        reply = control.discard()
    finally:
        publisher.undeclare()
    assert not control.recording and reply.state == pb.DISCARDED
    assert [d.state for d in running.client.demos("wave").demos] in ([], [pb.DISCARDED])
