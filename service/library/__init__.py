"""The skill library's queryables: skills and demonstrations, copies between cells, exports.

:mod:`.component` (list, show, delete), :mod:`.skill_copy` (a version copied in from another
cell, planned here first), :mod:`.export` (an MCAP file made on the service, as the reply).
"""
