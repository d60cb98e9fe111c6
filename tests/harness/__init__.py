"""Real services, processes, stores and hypothesis strategies for the reliability tests and the
benchmarks that run the same machinery longer (benchmarks/crash_loop.py, load.py).

On pytest's path through ``pythonpath = ["tests"]``; a benchmark puts ``tests/`` on its path
itself. One module per concept: cases, strategies, snapshots, answers, inprocess, processes,
seeding, crash, load, driver_loopback (a robot driver served by the real runner on loopback).
"""
