"""The one integer-set grammar of every option that takes several integers (``--k``, ``--c``, ``--grid-k``,
``--grid-c``, ``--seeds``, ``--episode-ids``, ``--discrete``).

    "5"          one value
    "1,2,5,10"   a list
    "1:15"       an inclusive range
    "5:40:5"     an inclusive range with a step
    "0:3,7"      any mix of the above
"""

from __future__ import annotations

from eqrl_offline.errors import EqrlError


def parse_int_set(text: str | None, flag: str, min_value: int | None = None, allow_empty: bool = False) -> list[int]:
    """The sorted distinct integers ``text`` names (grammar above); refuses bad syntax, empty sets and values below
    ``min_value`` by the option's name."""
    text = (text or "").strip()
    if not text:
        if allow_empty:
            return []
        raise EqrlError(flag, "is empty; expected a list like 1,2,5 or an inclusive range like 1:15")
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if part == "":
                continue
            if ":" in part:
                bits = [int(p) for p in part.split(":")]
                if len(bits) not in (2, 3) or (len(bits) == 3 and bits[2] < 1):
                    raise ValueError
                step = bits[2] if len(bits) == 3 else 1
                out += list(range(bits[0], bits[1] + 1, step))
            else:
                out.append(int(part))
    except ValueError:
        raise EqrlError(flag, f"{text!r} is not a list like 1,2,5 or an inclusive range like 1:15 or 5:40:5") from None
    if not out and not allow_empty:
        raise EqrlError(flag, f"{text!r} is an empty range")
    if min_value is not None and out and min(out) < min_value:
        raise EqrlError(flag, f"{text!r}: values must be >= {min_value}, got {min(out)}")
    return sorted(set(out))
