"""The library raises only its own errors: every error about bad input, bad options or the
environment is a :class:`skinning.errors.MocapskinError` (or a subclass such as ``ParseError``),
which the CLI prints as one line with exit status 1.

An AST scan of every module under ``skinning/``: a ``raise`` of a built-in exception that callers
would have to know about (ValueError, TypeError, AssertionError, KeyError, IndexError) or an
``assert`` (which ``python -O`` removes, and which gives a traceback, not a message) fails it.
Re-raising a caught exception (``raise``, ``raise error``) is fine; so is raising any class not
named here (a MocapskinError subclass; NotImplementedError for abstract methods). A library class
deriving from one of those built-ins (``class BadFile(MocapskinError, ValueError)``) fails it too:
callers catch MocapskinError, not the built-in.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from skinning.errors import MocapskinError, ParseError

from conftest import ROOT

LIBRARY = ROOT / "skinning"
FORBIDDEN = {"ValueError", "TypeError", "AssertionError", "KeyError", "IndexError"}

#: Modules exempt from the scan: none (every library module raises MocapskinError only).
ALLOWED: set = set()


def _allowed(relative: str) -> bool:
    return relative in ALLOWED or any(relative.startswith(p) for p in ALLOWED if p.endswith("/"))


def _raised_name(node: ast.Raise) -> str | None:
    """The class name of ``raise X(...)`` / ``raise X`` / ``raise module.X(...)``; None for a bare
    ``raise`` or a re-raise of a variable."""
    exc = node.exc
    if exc is None:
        return None
    if isinstance(exc, ast.Call):
        exc = exc.func
    if isinstance(exc, ast.Attribute):
        return exc.attr
    if isinstance(exc, ast.Name):
        return exc.id
    return None


def violations_in(code: str, relative: str) -> list[str]:
    """``file:line: what`` for each forbidden raise or assert in the source ``code`` of ``relative``."""
    found = []
    for node in sorted(ast.walk(ast.parse(code, filename=relative)), key=lambda n: getattr(n, "lineno", 0)):
        if isinstance(node, ast.Raise):
            name = _raised_name(node)
            if name in FORBIDDEN:
                found.append(f"{relative}:{node.lineno}: raise {name} (use MocapskinError or a subclass)")
        elif isinstance(node, ast.Assert):
            found.append(f"{relative}:{node.lineno}: assert (validate with an if and raise MocapskinError)")
        elif isinstance(node, ast.ClassDef):
            bases = {b.attr if isinstance(b, ast.Attribute) else getattr(b, "id", None) for b in node.bases}
            for name in sorted(bases & FORBIDDEN):
                found.append(f"{relative}:{node.lineno}: class {node.name} derives from {name} (use MocapskinError)")
    return found


def violations(path: Path) -> list[str]:
    return violations_in(path.read_text(encoding="utf-8"), path.relative_to(ROOT).as_posix())


def library_modules() -> list[Path]:
    return sorted(p for p in LIBRARY.rglob("*.py") if "__pycache__" not in p.parts)


def test_library_raises_only_mocapskin_errors():
    checked, found = 0, []
    for path in library_modules():
        if _allowed(path.relative_to(ROOT).as_posix()):
            continue
        checked += 1
        found += violations(path)
    assert checked >= 15, f"only {checked} modules scanned: is {LIBRARY} the library?"
    assert not found, "library modules raise built-in exceptions:\n" + "\n".join(found)


def test_the_scan_sees_what_it_forbids():
    code = """
def f(x):
    assert x, "no"
    if x < 0:
        raise ValueError("negative")
    if x > 9:
        raise builtins.KeyError(x)
    try:
        return {}[x]
    except KeyError as error:
        raise error
    except IndexError:
        raise
    raise errors.MocapskinError("fine")


class BadFile(MocapskinError, ValueError):
    pass


class Fine(MocapskinError):
    pass
"""
    assert violations_in(code, "probe.py") == [
        "probe.py:3: assert (validate with an if and raise MocapskinError)",
        "probe.py:5: raise ValueError (use MocapskinError or a subclass)",
        "probe.py:7: raise KeyError (use MocapskinError or a subclass)",
        "probe.py:17: class BadFile derives from ValueError (use MocapskinError)",
    ]


def test_parse_error_is_a_mocapskin_error_and_one_line():
    error = ParseError("a.asf", 3, "expected a number")
    assert isinstance(error, MocapskinError)
    assert str(error) == "a.asf:3: expected a number"


@pytest.mark.parametrize("module", ["skinning.asfamc", "skinning.weights", "skinning.exchange.weights",
                                    "skinning.exchange.obj", "skinning.exchange.meshes", "skinning.compare"])
def test_owned_modules_are_scanned(module):
    path = ROOT / (module.replace(".", "/") + ".py")
    assert path.exists() and not _allowed(path.relative_to(ROOT).as_posix())
