"""A skill version copied from one cell to another: read on the source, asked of the target.

The target's side (planning the copy there, storing it with its provenance) is
:mod:`skillcell.service.library.skill_copy`; this is the client that ``skillcell skills copy``
runs, over one session through the plant's router (docs/deployment.md).
"""

from __future__ import annotations

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient

COPY_TIMEOUT_S = 60.0  # the target plans the whole path with IK before it answers


def source_provenance(source: ServiceClient, cell: str, skill: pb.Skill) -> pb.SkillProvenance:
    """What the source cell says about the version it answered: cell, version, calibration."""
    provenance = pb.SkillProvenance(
        source_cell=cell,
        source_name=skill.summary.name,
        source_version=skill.summary.version,
        source_created=skill.summary.created,
    )
    try:
        calibration = source.query(source.keys.calibration, pb.Calibration)
    except ClientError as error:
        if error.code != pb.ErrorReply.NOT_FOUND:
            raise
        return provenance  # the source plans with its configured frames
    provenance.source_calibration_version = calibration.version
    provenance.source_base_T_tracker.CopyFrom(calibration.base_T_tracker)
    return provenance


def copy_between(
    client: ServiceClient,
    name: str,
    source_cell: str,
    target_cell: str,
    version: int | None = None,
    *,
    dry_run: bool = False,
) -> tuple[pb.SkillCopyReply, pb.SkillProvenance]:
    """Read ``name`` (``version``, default the latest) with its trajectory on ``source_cell``
    and ask ``target_cell`` to take it; the target's reply and the provenance sent."""
    if source_cell == target_cell:
        raise ClientError(f"--from and --to name the same cell {source_cell}")
    source = client.for_cell(source_cell)
    skill = source.skill(name, version=version, trajectory=True)
    provenance = source_provenance(source, source_cell, skill)
    target = client.for_cell(target_cell)
    request = pb.SkillCopyRequest(skill=skill, provenance=provenance, dry_run=dry_run)
    timeout = max(client.timeout_s, COPY_TIMEOUT_S)
    return target.copy_skill(name, request, timeout_s=timeout), provenance
