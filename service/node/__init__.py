"""The service node: one Zenoh session, its configuration, and what the components share.

:mod:`.service` runs the node (:class:`~skillcell.service.node.service.Service`) with the
components :mod:`.components` lists, in one session built by :mod:`.zenoh_config` (the one place
that builds a ``zenoh.Config``); :mod:`.context` is the component protocol, the context they
share and the errors they raise; :mod:`.config` reads the TOML; :mod:`.events` publishes Events.
"""
