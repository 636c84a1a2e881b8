"""A registry of named entries, some built in: what the knowledge variants (:mod:`ckmtool.knowledge`)
and the map architectures (:mod:`ckmtool.ckm.architecture`) are kept in.

An entry is registered once under its name (a duplicate is refused), a built-in entry cannot be
removed, and ``with registry.registered(entry):`` registers one for a block of code only. The
registry is a read-only mapping ``{name: entry}`` in the order of registration.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Generic, TypeVar

from ckmtool.errors import UserError

T = TypeVar("T")

__all__ = ["Registry"]


class Registry(Mapping[str, T], Generic[T]):
    """Named entries of one kind (``what``, e.g. ``"knowledge"``), keyed by ``name_of(entry)``.

    ``check(entry)`` (optional) refuses an entry before it is added (one :class:`UserError`).
    """

    def __init__(self, what: str, name_of: Callable[[T], str], check: Callable[[T], None] | None = None):
        self.what = what
        self._name_of = name_of
        self._check = check
        self._entries: dict[str, T] = {}
        self._builtin: set[str] = set()

    # the mapping
    def __getitem__(self, name: str) -> T:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    # registration
    def add(self, entry: T, *, builtin: bool = False) -> T:
        """Register ``entry`` under its name; returns it. ``builtin``: ckmtool's own, never removed."""
        if self._check is not None:
            self._check(entry)
        name = self._name_of(entry)
        if name in self._entries:
            raise UserError(f"{self.what} {name!r} is registered already")
        self._entries[name] = entry
        if builtin:
            self._builtin.add(name)
        return entry

    def remove(self, name: str) -> T:
        """Remove the entry registered as ``name``; returns it (a built-in one stays)."""
        if name in self._builtin:
            raise UserError(f"{self.what} {name!r} is built in and cannot be removed")
        if name not in self._entries:
            raise UserError(f"{self.what} {name!r} is not registered")
        return self._entries.pop(name)

    @contextmanager
    def registered(self, entry: T) -> Iterator[T]:
        """``with registry.registered(entry):`` the entry is registered inside the block only."""
        self.add(entry)
        try:
            yield entry
        finally:
            self.remove(self._name_of(entry))

    def require(self, name: str, message: str) -> T:
        """The entry registered as ``name``, else one :class:`UserError`: ``message`` formatted with
        ``name`` (its repr) and ``known`` (the registered names, comma-separated)."""
        entry = self._entries.get(name)
        if entry is None:
            raise UserError(message.format(name=repr(name), known=", ".join(self._entries)))
        return entry

    def is_builtin(self, name: str) -> bool:
        return name in self._builtin
