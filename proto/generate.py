"""Regenerate the committed Python code from the .proto schemas.

Run from the repository root::

    python -m skillcell.proto.generate            # writes proto/*_pb2.py and proto/*_pb2.pyi

``grpcio-tools`` (in the ``test`` extra) provides ``protoc``; the generated code imports with the
protobuf runtime pinned in pyproject.toml. A test regenerates into a temporary folder and compares
bytes, so a stale ``*_pb2.py`` fails the suite.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

PROTO_DIR = Path(__file__).resolve().parent


def proto_files() -> list[Path]:
    """The schema files, sorted."""
    return sorted(PROTO_DIR.glob("*.proto"))


def generate(out_dir: Path = PROTO_DIR) -> list[Path]:
    """Run protoc on every schema; return the files written to ``out_dir``."""
    from grpc_tools import protoc  # test extra: only needed to regenerate

    out_dir.mkdir(parents=True, exist_ok=True)
    schemas = [path.name for path in proto_files()]
    status = protoc.main(
        [
            "grpc_tools.protoc",
            f"--proto_path={PROTO_DIR}",
            f"--python_out={out_dir}",
            f"--pyi_out={out_dir}",
            *schemas,
        ]
    )
    if status != 0:
        raise RuntimeError(f"protoc failed with status {status}")
    stems = [Path(name).stem for name in schemas]
    return [out_dir / f"{stem}_pb2{suffix}" for stem in stems for suffix in (".py", ".pyi")]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=PROTO_DIR, help="output folder")
    args = parser.parse_args(argv)
    for path in generate(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
