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

    def with_motion(self, skeleton, motion, asf_path, amc_path) -> Pipeline:
        return replace(self, skeleton=skeleton, motion=motion, asf_path=asf_path, amc_path=amc_path)

    def require_motion(self, stage: str) -> None:
        if self.motion is None:
            raise StageOrderError(f"'{stage}' needs a motion: put 'parse ASF AMC' before it "
                                  f"(stages run in the order {ORDER})")
