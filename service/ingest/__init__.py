"""Tracker samples in: the recorder component and the compiled batch checks on its hot path.

:mod:`.recorder` opens and closes demonstrations on request and stores the samples that pass;
:mod:`.batches` checks a batch of samples against each open demo and counts it in;
:mod:`.tracker_batch` decodes and checks batches of ``TrackerSample`` payloads.
"""
