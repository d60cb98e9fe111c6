"""The Zenoh node of a robot cell: config, recorder, SQLite store, skill library, learner, executor.

:func:`.config.load` reads the TOML (``skillcell config --default`` prints every section),
:class:`Service` runs the node with the components its caller lists (``skillcell serve``:
:data:`COMPONENTS`, i.e. :class:`Recorder`, :class:`Library`, :class:`Learner`,
:class:`Executor`, :class:`Exporter`) in one Zenoh session, :class:`ServiceContext` is what
those components share (the protocol, :class:`Request` and the errors they raise are in
:mod:`.context`), :class:`ServiceClient` asks the node from another process, and :class:`Store`
is the SQLite data folder; :func:`export` and :func:`import_file` write and read MCAP files
(docs/recording.md). What stands in for hardware (simulated robot and tracker, the demo) is in
:mod:`.sim`.
The command line is ``skillcell`` (:mod:`.cli`, one module per command in :mod:`.commands`);
docs/service.md has the key space.

Names load on first use (``lazy_loader``), so a client command imports no learning code.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "client": ["ClientError", "ServiceClient", "open_client"],
        "config": ["Config", "ConfigError", "default_toml"],
        "context": [
            "Component",
            "ComponentFactory",
            "Request",
            "ServiceContext",
            "ServiceError",
            "bad_request",
            "not_found",
        ],
        "components": ["COMPONENTS"],
        "executor": ["Executor"],
        "exporter": ["Exporter"],
        "learner": ["Learner"],
        "library": ["Library"],
        "mcap_export": ["ExportRequest", "export"],
        "mcap_import": ["McapImportError", "import_file"],
        "node": ["Service", "StartupError"],
        "recorder": ["Recorder"],
        "store": ["NotFoundError", "Store", "StoreError"],
    },
)
