"""Tracker samples in: the recorder component and the compiled batch checks on its hot path.

:mod:`.recorder` opens and closes demonstrations on request and stores the samples that pass;
:mod:`.tracker_batch` decodes and checks batches of ``TrackerSample`` payloads.
"""
