"""The skill library's queryables: skills and demonstrations, listed, shown and deleted.

Keys (see proto/keys.py and docs/service.md):

- ``<prefix>/skills`` → SkillList (latest version per skill; ``?all=true`` every version)
- ``<prefix>/skills/<name>`` → Skill (``?version=N``, ``?trajectory=true``);
  ``?delete=<version>`` deletes that version and answers the deleted Skill summary
- ``<prefix>/demos`` and ``<prefix>/demos/<skill>`` → DemoList (``?state=complete``...);
  ``?delete=<demo id>`` deletes a finished demo and answers a DemoList with it
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import PARAM_ALL_VERSIONS, PARAM_DELETE, PARAM_STATE, PARAM_TRAJECTORY
from skillcell.proto.keys import PARAM_VERSION as PARAM_VER
from skillcell.service.node.context import ServiceError, bad_request, not_found
from skillcell.service.storage.provenance import ProvenanceTable, copied_from
from skillcell.service.storage.records import (
    demo_message,
    skill_message,
    summary_message,
)
from skillcell.service.storage.store import DEMO_STATES, NotFoundError

if TYPE_CHECKING:
    from skillcell.service.node.context import Request, ServiceContext


class Library:
    """Component: skill-library and demo-list queryables."""

    name = "library"

    def start(self, ctx: ServiceContext) -> None:
        self._ctx = ctx
        self._store = ctx.store
        keys = ctx.keys
        ctx.declare_queryable(keys.skills, self._on_skills, source=self.name)
        ctx.declare_queryable(keys.skill_any, self._on_skill, source=self.name)
        ctx.declare_queryable(keys.demos, self._on_demos, source=self.name)
        ctx.declare_queryable(keys.demos_of_any, self._on_demos, source=self.name)

    def close(self) -> None:
        """Nothing to stop: the context undeclares the queryables."""

    # --- skills -----------------------------------------------------------------------------
    def _on_skills(self, request: Request) -> pb.SkillList:
        records = self._store.list_skills(all_versions=request.flag(PARAM_ALL_VERSIONS))
        reply = pb.SkillList(skills=[summary_message(r) for r in records])
        copies = ProvenanceTable(self._store, create=False).all()
        for summary in reply.skills:
            provenance = copies.get((summary.name, summary.version))
            if provenance is not None:
                summary.copied_from = copied_from(provenance)
        return reply

    def _on_skill(self, request: Request) -> pb.Skill | None:
        name = self._ctx.keys.skill_of_key(request.key)
        if name is None or "*" in name:
            raise bad_request(f"{request.key}: ask for one skill by name, without wildcards")
        delete = request.integer(PARAM_DELETE)
        if PARAM_DELETE in request.parameters and delete is None:
            raise bad_request("delete needs a version: ?delete=<version>")
        try:
            if delete is not None:
                if (name, delete) in self._ctx.skills_in_use:
                    raise ServiceError(
                        pb.ErrorReply.BUSY,
                        f"skill {name} version {delete} is being executed: stop it first",
                    )
                record = self._store.delete_skill(name, delete)
                self._ctx.events.info(
                    self.name,
                    "skill.deleted",
                    f"deleted skill {name} version {delete}",
                    skill=name,
                    version=delete,
                )
                return pb.Skill(summary=summary_message(record))
            record = self._store.get_skill(name, request.integer(PARAM_VER))
            return skill_message(self._store, record, request.flag(PARAM_TRAJECTORY))
        except NotFoundError as exc:
            raise not_found(str(exc), skill=name) from exc

    # --- demos ------------------------------------------------------------------------------
    def _on_demos(self, request: Request) -> pb.DemoList | None:
        keys = self._ctx.keys
        skill: str | None = None
        if request.key != keys.demos:
            skill = keys.skill_of_demos_key(request.key)
            if skill is None:
                # <prefix>/demos/record belongs to the recorder; a wildcard is not a skill.
                request.ignore()
                return None
            if "*" in skill:
                raise bad_request(f"{request.key}: name one skill, without wildcards")
        delete = request.integer(PARAM_DELETE)
        if PARAM_DELETE in request.parameters and delete is None:
            raise bad_request("delete needs a demo id: ?delete=<id>")
        if delete is not None:
            return pb.DemoList(demos=[self._delete_demo(delete, skill)])
        state = request.parameters.get(PARAM_STATE) or None
        if state is not None and state not in DEMO_STATES:
            raise bad_request(
                f"unknown demo state {state!r}; expected one of {', '.join(DEMO_STATES)}"
            )
        records = self._store.list_demos(skill=skill, state=state)
        return pb.DemoList(demos=[demo_message(r) for r in records])

    def _delete_demo(self, demo_id: int, skill: str | None) -> pb.Demo:
        try:
            demo = self._store.get_demo(demo_id)
            if skill is not None and demo.skill != skill:
                raise not_found(f"demo {demo_id} belongs to skill {demo.skill}, not {skill}")
            if demo_id in self._ctx.demos_in_use:
                learns = " and ".join(self._ctx.demos_in_use.holders(demo_id)) or "a learn"
                raise ServiceError(
                    pb.ErrorReply.BUSY,
                    f"demo {demo_id} is being learned from by {learns}: retry when it ends",
                )
            deleted = self._store.delete_demo(demo_id)
        except NotFoundError as exc:
            raise not_found(str(exc)) from exc
        except ValueError as exc:
            raise ServiceError(pb.ErrorReply.BUSY, str(exc)) from exc
        self._ctx.events.info(
            self.name,
            "demo.deleted",
            f"deleted demo {demo_id} of {deleted.skill}",
            demo_id=demo_id,
            skill=deleted.skill,
        )
        return demo_message(deleted)
