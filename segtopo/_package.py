"""A stage grown into a package still behaves as the one module it was, also when patched.

When a stage module becomes a package (``segtopo/segment.py`` -> ``segtopo/segment/``), its
``__init__`` re-exports the names that code and tests use, and the functions move into
submodules that look their helpers up in their own globals. Code written against the one
module sometimes replaces such a helper (``monkeypatch.setattr(segtopo.segment,
"_segment_image", f)`` to count the frames a stack function segments, or a benchmark that
wraps ``segtopo.track.cell_table`` with a timer); on a plain package that would change the
package's attribute and nothing that the submodules call. :func:`forward_assignments`
makes an assignment to a package attribute also rebind that name in every submodule that
has it, which is what the assignment did to the one module.

Ground floor: imports nothing of segtopo.
"""

from __future__ import annotations

import sys
import types


class _ForwardingPackage(types.ModuleType):
    """A package whose attribute assignments reach the submodules holding the same name."""

    def __setattr__(self, name, value):
        super().__setattr__(name, value)
        if isinstance(value, types.ModuleType) or name.startswith("__"):
            return  # Python binding a submodule on import, or module machinery
        for sub in self.__dict__.get("_submodules", ()):
            if name in sub.__dict__:
                setattr(sub, name, value)


def forward_assignments(package: str, submodules) -> None:
    """Make assignments to ``package``'s attributes rebind them in ``submodules`` too.

    Parameters
    ----------
    package : str
        The package's ``__name__`` (call this at the end of its ``__init__``).
    submodules : iterable of module
        Its submodules that look the re-exported names up.
    """
    mod = sys.modules[package]
    mod._submodules = tuple(submodules)
    mod.__class__ = _ForwardingPackage
