#!/usr/bin/env python3
"""Checks the Parquet files `jointplan replay --export DIR` wrote against the run summary
it printed, with an independent reader (pyarrow).

Usage: check_exports.py SUMMARY_LOG EXPORT_DIR

SUMMARY_LOG is replay's standard error. Its `exported:` lines name each file and its row
count, `  exported:    DIR/poses.parquet (1004 rows)`. Every one of the six streams (poses,
percepts, events, coherences, assignments, plan_steps) must be listed, lie in EXPORT_DIR,
and read with pyarrow with exactly the rows the summary printed; its schema metadata must
hold `jointplan.schema_version` and `jointplan.record`; every `*_ns` column must be int64
without nulls, and each file must have at least one. Poses and plan steps must not be
empty (a replay that planned nothing is a failure here).

Prints one line per file; exits 1 on the first failure, 2 on bad usage.
"""

import re
import sys
from pathlib import Path

STREAMS = ["poses", "percepts", "events", "coherences", "assignments", "plan_steps"]
NON_EMPTY = {"poses", "plan_steps"}
LINE = re.compile(r"^\s*exported:\s+(.+) \((\d+) rows\)\s*$")
VERSION_KEY = b"jointplan.schema_version"
RECORD_KEY = b"jointplan.record"


class CheckError(Exception):
    """An export does not match the summary."""


def fail(what):
    raise CheckError(what)


def check(path, rows):
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    if table.num_rows != rows:
        fail(f"{path}: {table.num_rows} rows, the summary printed {rows}")
    metadata = table.schema.metadata or {}
    for key in (VERSION_KEY, RECORD_KEY):
        if key not in metadata:
            fail(f"{path}: schema metadata lacks {key.decode()} "
                 f"(keys: {sorted(k.decode() for k in metadata)})")
    times = [f for f in table.schema if f.name.endswith("_ns")]
    if not times:
        fail(f"{path}: no *_ns time stamp column (columns: {table.schema.names})")
    for field in times:
        # A list of nanosecond values (a plan step's joint overlaps) is int64 too.
        value_type = field.type.value_type if pa.types.is_list(field.type) else field.type
        if value_type != pa.int64():
            fail(f"{path}: column {field.name} is {field.type}, expected int64 (or a list of it)")
        if table.column(field.name).null_count:
            fail(f"{path}: column {field.name} has nulls")
    return (f"{rows} rows of {metadata[RECORD_KEY].decode()}, schema version "
            f"{metadata[VERSION_KEY].decode()}, int64 {', '.join(f.name for f in times)}")


def main(argv):
    if len(argv) != 3:
        print("usage: check_exports.py SUMMARY_LOG EXPORT_DIR", file=sys.stderr)
        return 2
    log, root = Path(argv[1]), Path(argv[2])
    if not log.is_file() or not root.is_dir():
        print(f"{log} must be a file and {root} a directory", file=sys.stderr)
        return 2
    listed = {}
    for line in log.read_text().splitlines():
        m = LINE.match(line)
        if m:
            listed[Path(m.group(1))] = int(m.group(2))
    try:
        by_stream = {p.stem: (p, n) for p, n in listed.items()}
        missing = [s for s in STREAMS if s not in by_stream]
        if missing:
            fail(f"{log}: no `exported:` line for {missing} (found {sorted(by_stream)})")
        for stream in STREAMS:
            path, rows = by_stream[stream]
            if path.resolve().parent != root.resolve():
                fail(f"{path}: not in {root}")
            if stream in NON_EMPTY and rows == 0:
                fail(f"{path}: the summary printed 0 rows")
            try:
                line = check(path, rows)
            except CheckError:
                raise
            except Exception as e:  # pyarrow refusing the file is a failure too
                fail(f"{path}: unreadable: {type(e).__name__}: {e}")
            print(f"ok  {path.name:<20} {line}")
    except CheckError as e:
        print(f"FAIL {e}", file=sys.stderr)
        return 1
    print(f"all {len(STREAMS)} exports in {root} match the summary")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
