"""TOML text that reads like the shipped scenario files.

One ``[table]`` per top-level table, arrays inline (``[600.0, 600.0]``,
``[[0.0, 0.0], [200.0, 0.0]]``) unless they do not fit on a line of
:data:`LINE` characters, then one element per line; tables below the first
level as inline tables. The one formatter of scenario text: the scenario that
a run records and writes (``scenario.toml``), ``mjtrack scenario`` and the
sweep's repeat commands all go through it.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

__all__ = ["toml_text", "toml_value", "LINE"]

LINE = 100  # an array longer than this inline goes one element per line


def toml_value(v: Any) -> str:
    """One TOML value: scalars, arrays inline, tables as inline tables."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return ("-inf" if v < 0 else "inf") if math.isinf(v) else "nan" if math.isnan(v) else repr(v)
    if isinstance(v, str):
        # a TOML basic string: JSON's escapes are TOML's, except that TOML also refuses a raw DEL
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"not a TOML value: {type(v).__name__}")


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def toml_text(doc: dict[str, Any]) -> str:
    """``doc`` (plain values and tables of them) as TOML text."""
    out: list[str] = []
    plain = {k: v for k, v in doc.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in doc.items() if isinstance(v, dict)}

    def pairs(d: dict[str, Any]) -> None:
        for k, v in d.items():
            text = f"{_key(k)} = {toml_value(v)}"
            if isinstance(v, (list, tuple)) and len(text) > LINE:
                items = ",\n".join(f"    {toml_value(x)}" for x in v)
                text = f"{_key(k)} = [\n{items},\n]"
            out.append(text)

    pairs(plain)
    for name, table in tables.items():
        if out:
            out.append("")
        out.append(f"[{_key(name)}]")
        pairs(table)
    return "\n".join(out) + "\n"
