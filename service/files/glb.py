"""Link meshes as binary glTF (GLB), the one embedded mesh format Foxglove places the same way
whatever its settings.

Foxglove's 3D panel (and Lichtblick's, the same code: ``ThreeDeeRender/ModelCache.ts``) loads a
``ModelPrimitive``'s embedded ``data`` by its ``media_type``: glTF is always turned from glTF's
Y-up to the panel's Z-up; an STL is turned only while the scene's "mesh up axis" setting is
"Y-up" (its default), so a Z-up STL stands on its side unless every viewer changes that setting;
a Collada file follows its ``<up_axis>``. So the meshes go in as GLB, their vertices turned from
the robot's Z-up link frames to glTF's Y-up here: Foxglove's turn brings them back.

Meshes come from binary or ASCII STL files (example-robot-data's collision twins of the visual
Collada meshes, as in :mod:`skillcell.robot.preview`); a GLB holds one mesh of one colour,
un-indexed triangles with their face normals (what STL carries).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

MEDIA_TYPE = "model/gltf-binary"
_FLOAT = 5126  # glTF componentType FLOAT
_ARRAY_BUFFER = 34962
_GLB_MAGIC = 0x46546C67  # "glTF"
_JSON = 0x4E4F534A
_BIN = 0x004E4942


class MeshError(ValueError):
    """A file that is not an STL mesh."""


def read_stl(path: str | Path) -> np.ndarray:
    """The triangles of an STL file (binary or ASCII).

    Returns
    -------
    array, shape (n_triangles, 3, 3)
        Vertex positions, in the file's units.
    """
    data = Path(path).read_bytes()
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * n:
            records = np.frombuffer(data, dtype=np.uint8, offset=84).reshape(n, 50)
            return records[:, 12:48].copy().view("<f4").reshape(n, 3, 3).astype(float)
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().startswith("solid"):
        raise MeshError(f"{path} is not an STL file")
    vertices = [
        [float(v) for v in line.split()[1:4]]
        for line in text.splitlines()
        if line.strip().startswith("vertex")
    ]
    if not vertices or len(vertices) % 3:
        raise MeshError(f"{path}: no whole triangles")
    return np.array(vertices).reshape(-1, 3, 3)


def z_up_to_y_up(points: np.ndarray) -> np.ndarray:
    """(x, y, z) → (x, z, -y): the rotation glTF readers (Foxglove) undo by +90° about x."""
    return np.stack([points[..., 0], points[..., 2], -points[..., 1]], axis=-1)


def glb(triangles: np.ndarray, color: tuple[float, float, float, float]) -> bytes:
    """A GLB file of one mesh: ``triangles`` (n, 3, 3) in glTF's Y-up frame, one colour (RGBA)."""
    positions = np.asarray(triangles, dtype=np.float32).reshape(-1, 3)
    faces = positions.reshape(-1, 3, 3)
    normals = np.cross(faces[:, 1] - faces[:, 0], faces[:, 2] - faces[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 0, normals / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    normals = np.repeat(normals.astype(np.float32), 3, axis=0)
    binary = positions.tobytes() + normals.tobytes()
    n = positions.shape[0]
    document = {
        "asset": {"version": "2.0", "generator": "skillcell"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "material": 0}]}],
        "materials": [
            {
                "pbrMetallicRoughness": {
                    "baseColorFactor": list(color),
                    "metallicFactor": 0.1,
                    "roughnessFactor": 0.6,
                }
            }
        ],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": n * 12, "target": _ARRAY_BUFFER},
            {"buffer": 0, "byteOffset": n * 12, "byteLength": n * 12, "target": _ARRAY_BUFFER},
        ],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": _FLOAT,
                "count": n,
                "type": "VEC3",
                "min": positions.min(axis=0).tolist() if n else [0, 0, 0],
                "max": positions.max(axis=0).tolist() if n else [0, 0, 0],
            },
            {"bufferView": 1, "componentType": _FLOAT, "count": n, "type": "VEC3"},
        ],
    }
    text = json.dumps(document, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned: JSON padded with spaces
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return (
        struct.pack("<III", _GLB_MAGIC, 2, total)
        + struct.pack("<II", len(text), _JSON)
        + text
        + struct.pack("<II", len(binary), _BIN)
        + binary
    )
