"""The state handed from stage to stage along the chain (plain references, no math)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from skinning.errors import MocapskinError

ORDER = "parse -> bind -> skin -> export"


class StageOrderError(MocapskinError):
    """A stage ran before the stage it needs."""


@dataclass(frozen=True)
class Pipeline:
    """What the chain has so far: the parsed skeleton and motion (later: mesh, binding, frames)."""

    skeleton: object = None
    motion: object = None
    asf_path: str | None = None
    amc_path: str | None = None
    binding: object = None
    mesh_path: str | None = None
    methods: tuple = ()
    normals: bool = False
    chunk_frames: int | None = None
    quiet: bool = False
    progress: bool | None = None

    def with_motion(self, skeleton, motion, asf_path, amc_path) -> Pipeline:
        """A new motion; a binding made for an earlier skeleton does not carry over."""
        return replace(self, skeleton=skeleton, motion=motion, asf_path=asf_path, amc_path=amc_path,
                       binding=None, mesh_path=None, methods=())

    def with_binding(self, binding, mesh_path) -> Pipeline:
        return replace(self, binding=binding, mesh_path=mesh_path)

    def with_skinning(self, methods, normals, chunk_frames) -> Pipeline:
        return replace(self, methods=tuple(dict.fromkeys(methods)), normals=normals, chunk_frames=chunk_frames)

    def require_binding(self, stage: str) -> None:
        self.require_motion(stage)
        if self.binding is None:
            raise StageOrderError(f"'{stage}' needs a bound mesh: put 'bind MESH' after 'parse' "
                                  f"(stages run in the order {ORDER})")

    def require_motion(self, stage: str) -> None:
        if self.motion is None:
            raise StageOrderError(f"'{stage}' needs a motion: put 'parse ASF AMC' before it "
                                  f"(stages run in the order {ORDER})")
