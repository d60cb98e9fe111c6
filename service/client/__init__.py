"""The client side: what a command or another process uses to ask a running service.

:mod:`.session` (:class:`~skillcell.service.client.session.ServiceClient`, the client flags, errors
from replies), :mod:`.skill_copy` (a skill copied from one cell to another, asked of both).
"""
