"""The grammar of run names: trained policies, non-learned references and damaged-city jobs.

========================  =========  ==========  ========  ==========
name                      kind       knowledge   cep_m     world
========================  =========  ==========  ========  ==========
``pec-cep5``              policy     pec         5.0       original
``planner``, ``greedy``,  planner,   None        None      original
``tour``                  greedy,
                          tour
``planner-ckm-cep5``      planner    ckm         5.0       original
``greedy-los-cep5``       greedy     los         5.0       original
``pec-damaged``           policy     pec         None      damaged
========================  =========  ==========  ========  ==========

A CEP is written with ``f"{cep_m:g}"`` (``cep5``, ``cep0.5``), and ``str(RunName.parse(s)) == s``
for every accepted ``s``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ckmtool.errors import UserError

POLICY = "policy"
"""Kind of a trained PPO run (a folder under ``<out>/policy/``)."""
PLANNER = "planner"
"""Kind of the planner reference (ckmtool.planners.OraclePlanner)."""
GREEDY = "greedy"
"""Kind of the observation-only reference (ckmtool.planners.GreedyPolicy)."""
TOUR = "tour"
"""Kind of the near-optimal planner with the true channel (ckmtool.tour_planner.TourPlanner)."""
REFERENCES = (PLANNER, GREEDY, TOUR)
"""Kinds of the non-learned references."""
ORIGINAL, DAMAGED = "original", "damaged"
"""The two worlds a run is flown in."""
ORACLE = "oracle"
"""Knowledge of the bare references ``planner`` and ``greedy`` (the true channel)."""

_KNOWLEDGE = r"[a-z]+"
_CEP = r"cep(?P<cep>[0-9][0-9.e+-]*)"
_PATTERNS = (
    (re.compile(rf"(?P<kind>{PLANNER}|{GREEDY}|{TOUR})"), ORIGINAL),
    (re.compile(rf"(?P<kind>{PLANNER}|{GREEDY})-(?P<knowledge>{_KNOWLEDGE})-{_CEP}"), ORIGINAL),
    (re.compile(rf"(?P<knowledge>{_KNOWLEDGE})-{DAMAGED}"), DAMAGED),
    (re.compile(rf"(?P<knowledge>{_KNOWLEDGE})-{_CEP}"), ORIGINAL),
)
_GRAMMAR = (
    "<knowledge>-cep<k>, planner, greedy, tour, planner-<knowledge>-cep<k>, greedy-<knowledge>-cep<k> "
    "or <knowledge>-damaged"
)


@dataclass(frozen=True)
class RunName:
    """A parsed run name; ``str()`` writes it back exactly."""

    kind: str = POLICY
    """``policy`` (trained PPO run), ``planner`` or ``greedy`` (non-learned references)."""
    knowledge: str | None = None
    """Channel knowledge (oracle, los, ckm, pec, os); None for the bare ``planner``/``greedy``."""
    cep_m: float | None = None
    """CEP of the reported user positions; None for the bare references and damaged-city jobs. [m]"""
    world: str = ORIGINAL
    """``original`` or ``damaged`` (the job names ``<knowledge>-damaged`` of the damaged city)."""

    def __post_init__(self):
        if self.kind not in (POLICY, *REFERENCES):
            raise UserError(f"run kind must be one of {(POLICY, *REFERENCES)}, got {self.kind!r}")
        if self.world not in (ORIGINAL, DAMAGED):
            raise UserError(f"run world must be {ORIGINAL!r} or {DAMAGED!r}, got {self.world!r}")
        bare = self.knowledge is None and self.cep_m is None
        if self.knowledge is not None and not re.fullmatch(_KNOWLEDGE, self.knowledge):
            raise UserError(f"knowledge in a run name must be lower-case letters, got {self.knowledge!r}")
        if self.world == DAMAGED:
            if self.kind != POLICY or self.knowledge is None or self.cep_m is not None:
                raise UserError("a damaged-city run name is <knowledge>-damaged")
        elif self.kind == POLICY and (self.knowledge is None or self.cep_m is None):
            raise UserError("a policy run name needs a knowledge and a CEP (<knowledge>-cep<k>)")
        elif self.kind == TOUR and not bare:
            raise UserError(f"the {TOUR} planner knows the true channel: its run name is {TOUR!r} alone")
        elif self.kind in REFERENCES and not bare and (self.knowledge is None or self.cep_m is None):
            raise UserError(f"a reference run name is {self.kind} or {self.kind}-<knowledge>-cep<k>")
        if self.cep_m is not None and not self.cep_m >= 0:
            raise UserError(f"CEP in a run name must be >= 0, got {self.cep_m}")

    # ------------------------------------------------------------------------------ constructors
    @classmethod
    def policy(cls, knowledge: str, cep_m: float) -> RunName:
        """A trained run ``<knowledge>-cep<k>``."""
        return cls(POLICY, knowledge, float(cep_m))

    @classmethod
    def reference(cls, kind: str, knowledge: str | None = None, cep_m: float | None = None) -> RunName:
        """``planner`` / ``greedy``, or ``<kind>-<knowledge>-cep<k>``."""
        return cls(kind, knowledge, None if cep_m is None else float(cep_m))

    @classmethod
    def damaged(cls, knowledge: str) -> RunName:
        """The damaged-city job ``<knowledge>-damaged``."""
        return cls(POLICY, knowledge, None, DAMAGED)

    @classmethod
    def parse(cls, text: str) -> RunName:
        """Parse a run name; a :class:`~ckmtool.errors.UserError` names the grammar when it is not one."""
        text = str(text)
        for pattern, world in _PATTERNS:
            m = pattern.fullmatch(text)
            if m is None:
                continue
            groups = m.groupdict()
            cep_m = None
            if groups.get("cep") is not None:
                try:
                    cep_m = float(groups["cep"])
                except ValueError:
                    break
            if groups.get("kind") is None and groups.get("knowledge") in REFERENCES:
                break  # "planner-cep5": a reference needs its knowledge
            run = cls(groups.get("kind") or POLICY, groups.get("knowledge"), cep_m, world)
            if str(run) != text:
                raise UserError(f"run name {text!r}: write the CEP as {run}")
            return run
        raise UserError(f"run name {text!r} must look like {_GRAMMAR}")

    @classmethod
    def is_valid(cls, text: str) -> bool:
        """True when ``text`` parses."""
        try:
            cls.parse(text)
        except UserError:
            return False
        return True

    # ------------------------------------------------------------------------------ properties
    @property
    def is_reference(self) -> bool:
        """A non-learned reference (``planner``/``greedy``...), not a folder under ``<out>/policy/``."""
        return self.kind in REFERENCES

    @property
    def spec(self) -> tuple[str, float]:
        """``(knowledge, cep_m)`` a reference plans from: the bare names use the true channel at CEP 0."""
        if self.knowledge is None:
            return ORACLE, 0.0
        return self.knowledge, float(self.cep_m or 0.0)

    @property
    def prefix(self) -> str:
        """The first part of the name: the knowledge of a policy, the kind of a reference."""
        return self.kind if self.is_reference else str(self.knowledge)

    def __str__(self) -> str:
        if self.world == DAMAGED:
            return f"{self.knowledge}-{DAMAGED}"
        if self.kind in REFERENCES and self.knowledge is None:
            return self.kind
        tail = f"{self.knowledge}-cep{self.cep_m:g}"
        return tail if self.kind == POLICY else f"{self.kind}-{tail}"
