"""The wire format: ``skillcell.proto``, the Python generated from it, and every key expression.

:mod:`skillcell.proto.skillcell_pb2` holds the messages (import it as ``pb``), :mod:`.codec`
encodes and decodes them as protobuf or JSON by the Zenoh encoding, and :class:`Keys` builds every
key expression of a cell's key space (docs/service.md). Regenerate the code with
``python -m skillcell.proto.generate``.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["codec", "keys", "skillcell_pb2"],
    submod_attrs={
        "codec": ["CodecError", "WireFormat", "decode", "encode"],
        "keys": ["DEFAULT_CELL", "InvalidNameError", "Keys", "check_name", "check_skill_name"],
    },
)
