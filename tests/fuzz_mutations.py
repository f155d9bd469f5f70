"""Mutations of a LeRobot dataset or an eqrl store on disk, for the reader fuzz (tests/fuzz_readers.py).

Every choice goes through a :class:`Chooser`, so the same mutations run under hypothesis (``HypothesisChooser``: drawn,
shrunk, replayed) and under a seeded ``random.Random`` (``RandomChooser``: the big run of scripts/fuzz_readers.py).
A mutation edits the files in place and returns a short description (``kind:file:what``) for the report. This module
holds the generic ones (bytes, JSON, parquet); tests/fuzz_layout.py the ones that know a dataset's or a store's layout.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


class RandomChooser:
    def __init__(self, seed: str | int):
        self.r = random.Random(seed)

    def int(self, lo: int, hi: int) -> int:  # inclusive
        return self.r.randint(lo, hi)

    def choice(self, seq):
        seq = list(seq)
        return seq[self.r.randrange(len(seq))]


class HypothesisChooser:
    def __init__(self, data):
        self.data = data

    def int(self, lo: int, hi: int) -> int:
        from hypothesis import strategies as st

        return self.data.draw(st.integers(lo, hi))

    def choice(self, seq):
        from hypothesis import strategies as st

        return self.data.draw(st.sampled_from(list(seq)))


WEIRD = [None, True, False, 0, -1, 1, 7, 2**31, 2**63, -(2**63), 2**64, 1.5, -0.0, 1e308, float("nan"), float("inf"),
         "", "x", "7", "../x", "/etc/passwd", [], [7], [0], [-1], [7, 1], ["7"], [[7]], {}, {"a": 1}, {"dtype": "video"}]
NONFINITE = [float("nan"), float("inf"), float("-inf"), 1e38, -1e308, 3.4e38]
BIG_INTS = [-1, 0, 1, 2, 999, 2**31, 2**62, -(2**63), 10**6]
NAMES = ["observation.environment_state", "next.reward", "next.success", "next.done", "index", "task_index", "x",
         "observation.images.front", "observation.images.wrist", "videos/observation.images.front/chunk_index",
         "observation.state", "action", "length", "episode_index", "tasks", "task"]

def _regular(path: Path) -> bool:
    """A regular file (not a FIFO a read would wait on forever, not a link, not a folder)."""
    return path.is_file() and not path.is_symlink()


# ---- bytes ------------------------------------------------------------------------------------------------------------
def truncate(path: Path, ch) -> str:
    if not _regular(path):
        return "not a regular file"
    data = path.read_bytes()
    mode = ch.choice(["empty", "tail", "anywhere"])
    n = 0 if mode == "empty" or not data else (len(data) - ch.int(1, min(64, len(data))) if mode == "tail"
                                                 else ch.int(0, len(data) - 1))
    path.write_bytes(data[:n])
    return f"to {n} of {len(data)} bytes"


def bitflip(path: Path, ch) -> str:
    if not _regular(path):
        return "not a regular file"
    data = bytearray(path.read_bytes())
    if not data:
        return "empty file"
    spots = []
    for _ in range(ch.int(1, 8)):
        lo = max(0, len(data) - 256) if ch.int(0, 1) else 0  # the footer of a parquet file, or anywhere
        i = ch.int(lo, len(data) - 1)
        data[i] ^= 1 << ch.int(0, 7)
        spots.append(i)
    path.write_bytes(bytes(data))
    return f"bits at {spots}"


# ---- JSON and JSON lines ----------------------------------------------------------------------------------------------
def _walk(doc, ch):
    """(parent, key) of a node reached by a random walk from the root (top-level fields are the likeliest)."""
    parent, key, node = None, None, doc
    while True:
        kids = list(node.keys()) if isinstance(node, dict) else list(range(len(node))) if isinstance(node, list) else []
        if not kids or (parent is not None and ch.int(0, 2) == 0):
            return parent, key
        parent, key = node, ch.choice(kids)
        node = parent[key]


def _leaves(doc, path=()):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _leaves(v, (*path, i))
    else:
        yield path, doc


def _set(doc, path, value):
    for k in path[:-1]:
        doc = doc[k]
    doc[path[-1]] = value


def json_edit(doc, kind: str, ch) -> str:
    """One edit of a parsed JSON document, in place: another type, a removed node, an added node, a non-finite number."""
    if kind == "nonfinite":
        nums = [p for p, v in _leaves(doc) if isinstance(v, int | float) and not isinstance(v, bool) and p]
        if not nums:
            return "no numbers"
        p = ch.choice(nums)
        _set(doc, p, ch.choice(NONFINITE))
        return f"{'/'.join(map(str, p))} non-finite"
    parent, key = _walk(doc, ch)
    if parent is None:
        if kind == "extra" and isinstance(doc, dict):
            doc[ch.choice(NAMES)] = ch.choice(WEIRD)
            return "root: extra key"
        return "root untouched"
    if kind == "dtype":
        parent[key] = ch.choice(WEIRD)
        return f"{key}: another type"
    if kind == "drop":
        del parent[key]
        return f"{key}: removed"
    node = parent[key]
    if ch.int(0, 9) == 0:  # nested past the parser's recursion limit
        parent[key] = DEEP
        return f"{key}: nested 100000 deep"
    if isinstance(node, dict):
        node[ch.choice(NAMES)] = ch.choice(WEIRD + [node.copy()])
    elif isinstance(node, list):
        node.insert(ch.int(0, len(node)), ch.choice(WEIRD))
    else:
        parent[key] = [node, node]
    return f"{key}: extra"


class _Deep:
    """A marker json_edit puts in place of a value; _dumps writes it as 100000 nested lists."""


DEEP = _Deep()


def _dumps(doc) -> str:
    text = json.dumps(doc, default=lambda o: "\x00DEEP\x00")
    return text.replace('"\\u0000DEEP\\u0000"', "[" * 100000 + "]" * 100000)


def edit_json_file(path: Path, kind: str, ch) -> str:
    if not _regular(path):
        return "not a regular file"
    try:
        doc = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError, RecursionError):
        return "unreadable already"
    what = json_edit(doc, kind, ch)
    path.write_text(_dumps(doc))
    return what


def edit_jsonl_file(path: Path, kind: str, ch) -> str:
    if not _regular(path):
        return "not a regular file"
    try:
        rows = [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]
    except (ValueError, UnicodeDecodeError, RecursionError):
        return "unreadable already"
    if not rows:
        return "no rows"
    if kind == "rows":
        op = ch.choice(["drop", "dup", "reverse", "blank", "garbage"])
        i = ch.int(0, len(rows) - 1)
        lines = [json.dumps(r) for r in rows]
        if op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "reverse":
            lines.reverse()
        elif op == "blank":
            lines.insert(i, "   ")
        else:
            lines.insert(i, ch.choice(["[1, 2]", "7", "null", '"x"', "{", "{}"]))
        path.write_text("\n".join(lines) + "\n")
        return f"line {i}: {op}"
    i = ch.int(0, len(rows) - 1)
    what = json_edit(rows[i], kind, ch) if kind != "episodes" else _episode_field(rows[i], ch)
    path.write_text("".join(_dumps(r) + "\n" for r in rows))
    return f"line {i}: {what}"


def _episode_field(row: dict, ch) -> str:
    key = ch.choice([k for k in ("episode_index", "length", "tasks", "task_index", "task", "stats") if k in row] or list(row))
    v = row[key]
    if isinstance(v, int) and not isinstance(v, bool):
        row[key] = ch.choice([v + 1, v - 1, 0, -1, 2**40, v * 2])
    elif isinstance(v, dict):  # episode stats: one feature's count or a stat
        f = ch.choice(list(v)) if v else None
        if f and isinstance(v[f], dict) and v[f]:
            s = ch.choice(list(v[f]))
            v[f][s] = ch.choice([[0], [-1], [], [1.0] * 3, None, "x", [[1.0]]])
    else:
        row[key] = ch.choice(WEIRD)
    return f"{key} changed"


# ---- parquet -----------------------------------------------------------------------------------------------------------
def _other_type(col: pa.ChunkedArray, n: int, ch) -> pa.Array:
    kind = ch.choice(["null", "string", "int", "float", "bool", "list_float", "list_str", "fixed_int", "struct",
                      "binary", "cast"])
    if kind == "null":
        return pa.nulls(n, type=col.type)
    if kind == "string":
        return pa.array([str(v) for v in col.to_pylist()], pa.string())
    if kind == "int":
        return pa.array(np.arange(n) * ch.choice([0, 1, -1, 2**40]), ch.choice([pa.int64(), pa.int32(), pa.uint8()]))
    if kind == "float":
        return pa.array(np.linspace(-1, 1, n), ch.choice([pa.float32(), pa.float64(), pa.float16()]))
    if kind == "bool":
        return pa.array([i % 2 == 0 for i in range(n)])
    if kind == "list_float":
        w = ch.int(0, 9)
        return pa.array([[0.5] * (w if ch.int(0, 3) else (i % 3)) for i in range(n)], pa.list_(pa.float32()))
    if kind == "list_str":
        return pa.array([["a"] * 7 for _ in range(n)], pa.list_(pa.string()))
    if kind == "fixed_int":
        w = ch.int(1, 8)
        return pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(n * w, np.int16)), w)
    if kind == "struct":
        return pa.array([{"bytes": b"x", "path": None} if ch.int(0, 1) else {"a": 1} for _ in range(1)] * n)
    if kind == "binary":
        return pa.array([b"\x89PNG" * (i % 3) for i in range(n)], pa.binary())
    target = ch.choice([pa.int8(), pa.float32(), pa.string(), pa.large_string(), pa.int64(), pa.float64()])
    try:
        return col.combine_chunks().cast(target, safe=False)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return pa.nulls(n, type=target)


def _with_nonfinite(col: pa.ChunkedArray, ch) -> pa.Array | None:
    arr = col.combine_chunks()
    typ = arr.type
    nested = pa.types.is_list(typ) or pa.types.is_fixed_size_list(typ) or pa.types.is_large_list(typ)
    values = arr.values if nested else arr
    if not pa.types.is_floating(values.type) or len(values) == 0 or values.null_count:
        return None
    v = values.to_numpy(zero_copy_only=False).copy()
    for _ in range(ch.int(1, 3)):
        v[ch.int(0, len(v) - 1)] = ch.choice(NONFINITE)
    new_values = pa.array(v.astype(values.type.to_pandas_dtype()), values.type)
    if pa.types.is_fixed_size_list(typ):
        return pa.FixedSizeListArray.from_arrays(new_values, typ.list_size)
    if nested:
        return type(arr).from_arrays(arr.offsets, new_values)
    return new_values


def _perturb(col: pa.ChunkedArray, n: int, ch) -> pa.Array:
    """The same type, some values moved: off by one, zero, negative, huge, NaN; a list column emptied."""
    arr = col.combine_chunks()
    vals = arr.to_pylist()
    i = ch.int(0, n - 1)
    v = vals[i]
    if isinstance(v, bool) or v is None:
        vals[i] = None
    elif isinstance(v, int):
        vals[i] = ch.choice([v + 1, v - 1, 0, -1, 2**31, -(2**40), v * 3])
    elif isinstance(v, float):
        vals[i] = ch.choice([v + 1.0, -v - 1.0, 0.0, 1e9, float("nan"), float("inf")])
    elif isinstance(v, list):
        vals[i] = ch.choice([[], v[:1] * 3, list(reversed(v))]) if v else [v]
    elif isinstance(v, str):
        vals[i] = ch.choice(["", "zzz", v * 2, "../x"])
    try:
        return pa.array(vals, arr.type)
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
        return pa.array(vals)


def _rows(t: pa.Table, ch) -> tuple[pa.Table, str]:
    n = t.num_rows
    op = ch.choice(["drop", "dup", "reverse", "shuffle", "double", "empty", "set_int", "regroup"])
    if op == "regroup":  # the same rows in row groups of another size: a valid file, written differently
        return t, f"regroup:{ch.int(1, max(n // 2, 1))}"
    if op == "drop":
        i = ch.int(0, n - 1)
        return t.take([j for j in range(n) if j != i]), f"row {i} dropped"
    if op == "dup":
        i = ch.int(0, n - 1)
        return t.take([*range(i + 1), *range(i, n)]), f"row {i} doubled"
    if op == "reverse":
        return t.take(list(range(n - 1, -1, -1))), "rows reversed"
    if op == "shuffle":
        idx = list(range(n))
        random.Random(ch.int(0, 2**31)).shuffle(idx)
        return t.take(idx), "rows shuffled"
    if op == "double":
        return pa.concat_tables([t, t]), "rows twice"
    if op == "empty":
        return t.slice(0, 0), "all rows removed"
    ints = [c for c in t.column_names if pa.types.is_integer(t.schema.field(c).type)]
    if not ints:
        return t, "no int column"
    c = ch.choice(ints)
    vals = t.column(c).to_pylist()
    i = ch.int(0, n - 1)
    vals[i] = ch.choice(BIG_INTS + [n, n + 1])
    return t.set_column(t.column_names.index(c), c, pa.array(vals, pa.int64())), f"{c}[{i}] = {vals[i]}"


def write_like(t: pa.Table, path: Path, sizes: list[int]) -> None:
    """``t`` written with the row groups ``sizes`` had (a store's images.parquet: one per episode) when the row
    count is unchanged, else as one row group."""
    if sum(sizes) != t.num_rows or len(sizes) < 2:
        pq.write_table(t, path)
        return
    with pq.ParquetWriter(path, t.schema) as w:
        at = 0
        for n in sizes:
            w.write_table(t.slice(at, n), row_group_size=max(n, 1))
            at += n


def _read(path: Path) -> tuple[pa.Table, list[int]] | None:
    if not _regular(path):
        return None
    try:
        md = pq.read_metadata(path)
        return pq.read_table(path), [md.row_group(i).num_rows for i in range(md.num_row_groups)]
    except Exception:  # noqa: BLE001 - already damaged by an earlier mutation of the same case
        return None


def edit_parquet_file(path: Path, kind: str, ch, columns: list[str] | None = None) -> str:
    got = _read(path)
    if got is None:
        return "unreadable already"
    t, sizes = got
    n = t.num_rows
    names = [c for c in (columns or t.column_names) if c in t.column_names] or t.column_names
    if kind == "rows":
        if n == 0:
            return "no rows"
        t, what = _rows(t, ch)
        if what.startswith("regroup:"):
            pq.write_table(t, path, row_group_size=int(what.split(":")[1]))
            return f"rewritten in row groups of {what.split(':')[1]} rows"
    elif kind == "drop":
        c = ch.choice(names)
        t, what = t.drop_columns([c]), f"{c} removed"
    elif kind == "extra":
        c = ch.choice(NAMES)
        t, what = t.append_column(c, _other_type(t.column(0), n, ch)), f"{c} added"
    elif kind == "nonfinite":
        floats = [c for c in names if _with_nonfinite(t.column(c), ch) is not None]
        if not floats:
            return "no float column"
        c = ch.choice(floats)
        t, what = t.set_column(t.column_names.index(c), c, _with_nonfinite(t.column(c), ch)), f"{c} non-finite"
    elif kind == "episodes":
        if n == 0:
            return "no rows"
        c = ch.choice(names)
        t, what = t.set_column(t.column_names.index(c), c, _perturb(t.column(c), n, ch)), f"{c} perturbed"
    else:  # dtype
        c = ch.choice(names)
        t, what = t.set_column(t.column_names.index(c), c, _other_type(t.column(c), n, ch)), f"{c} retyped"
    write_like(t, path, sizes)
    return what
