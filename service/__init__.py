"""The Zenoh node of a robot cell, one folder per capability.

- :mod:`.node` — the node (:class:`Service`), its config (:func:`.node.config.load`; ``skillcell
  config --default`` prints every section), the context its components share
  (:class:`ServiceContext`, :class:`Request`, the errors), the Zenoh config, Events;
- the components ``skillcell serve`` starts (:data:`COMPONENTS`): :class:`Recorder`
  (:mod:`.ingest`), :class:`Library`, :class:`SkillCopier` and :class:`Exporter` (:mod:`.library`),
  :class:`Learner` (:mod:`.learner`), :class:`Calibrator` (:mod:`.calibration`),
  :class:`Executor` (:mod:`.executor`), the optional ROS 2 bridge (:mod:`.ros2`);
- :mod:`.storage` — the SQLite data folder (:class:`Store`) and its records on the wire;
- :mod:`.client` — :class:`ServiceClient`, what commands use to ask the node;
- :mod:`.runtime` — CPU scheduling, child lifetimes, the paced loop;
- :mod:`.files` — MCAP export (:func:`export`) and import (:func:`import_file`), execution
  recordings, CSV demonstrations, plots (docs/recording.md);
- :mod:`.sim` — what stands in for hardware (simulated robot and tracker, marker) and the
  one-command showcase, ``skillcell demo``; nothing in a real cell imports it.

The command line is ``skillcell`` (:mod:`.cli`, one module per command in :mod:`.commands`);
docs/service.md has the key space.

Names load on first use (``lazy_loader``), so a client command imports no learning code.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "client.session": ["ClientError", "ServiceClient", "open_client"],
        "node.config": ["Config", "ConfigError", "default_toml"],
        "node.context": [
            "Component",
            "ComponentFactory",
            "Request",
            "ServiceContext",
            "ServiceError",
            "bad_request",
            "not_found",
        ],
        "node.components": ["COMPONENTS"],
        "node.service": ["Service", "StartupError"],
        "executor": ["Executor"],
        "library.component": ["Library"],
        "library.export": ["Exporter"],
        "library.skill_copy": ["SkillCopier"],
        "calibration.component": ["Calibrator"],
        "learner.component": ["Learner"],
        "ingest.recorder": ["Recorder"],
        "files.mcap_export": ["ExportRequest", "export"],
        "files.mcap_import": ["McapImportError", "import_file"],
        "storage.store": ["NotFoundError", "Store", "StoreError"],
    },
)
