#!/usr/bin/env python3
"""Checks files written by jointplan with independent readers (the `mcap` and `pyarrow`
Python packages), so that a bug shared by jointplan's writer and reader cannot hide.

Usage: check_outputs.py DIR

DIR holds `*.mcap`, `*.arrow` / `*.ipc` / `*.feather` and `*.parquet` files, and optionally
`expected.json` with per-file expectations:

    {"trial.mcap": {"robots": {"r1": 502, "r2": 502}}, "trial.parquet": {"rows": 1004}}

MCAP files: every channel has topic `/robots/<id>/observation`, message encoding `json`,
schema `jointplan.Observation` with encoding `jsonschema`; log times never decrease along a
channel (in file order); every message parses as JSON with `robot` = the topic's id and
`t_ns` = log time = publish time; the `jointplan.task` metadata, if present, parses and
matches its CRC; per-robot message counts match `robots`.

Arrow IPC and Parquet files: `jointplan.schema_version` is in the schema metadata; `t_ns`
(and every other `*_ns` column) is int64; the row count matches `rows`.

Prints one line per file checked; exits 1 with a message on the first file that fails, 2 on
bad usage. Requires `pip install mcap pyarrow`.
"""

import json
import re
import sys
import zlib
from collections import Counter
from pathlib import Path

TOPIC = re.compile(r"^/robots/([^/]+)/observation$")
MCAP_EXT = {".mcap"}
IPC_EXT = {".arrow", ".ipc", ".feather"}
PARQUET_EXT = {".parquet"}
VERSION_KEY = b"jointplan.schema_version"
RECORD_KEY = b"jointplan.record"


class CheckError(Exception):
    """A file does not meet an expectation."""


def fail(path, what):
    raise CheckError(f"{path}: {what}")


def check_mcap(path, expect):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        counts = Counter()
        last_log_time = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            m = TOPIC.match(channel.topic)
            if not m:
                fail(path, f"channel {channel.id} has topic {channel.topic!r}, "
                           "expected /robots/<id>/observation")
            robot = m.group(1)
            if channel.message_encoding != "json":
                fail(path, f"{channel.topic}: message encoding {channel.message_encoding!r}, "
                           "expected 'json'")
            if schema is None:
                fail(path, f"{channel.topic}: channel has no schema")
            if schema.encoding != "jsonschema":
                fail(path, f"{channel.topic}: schema encoding {schema.encoding!r}, "
                           "expected 'jsonschema'")
            if schema.name != "jointplan.Observation":
                fail(path, f"{channel.topic}: schema {schema.name!r}, "
                           "expected 'jointplan.Observation'")
            prev = last_log_time.get(channel.id)
            if prev is not None and message.log_time < prev:
                fail(path, f"{channel.topic}: log time goes back from {prev} to "
                           f"{message.log_time} (sequence {message.sequence})")
            last_log_time[channel.id] = message.log_time
            try:
                obs = json.loads(message.data)
            except ValueError as e:
                fail(path, f"{channel.topic} at {message.log_time}: message is not JSON: {e}")
            if not isinstance(obs, dict):
                fail(path, f"{channel.topic} at {message.log_time}: message is not an object")
            if obs.get("t_ns") != message.log_time:
                fail(path, f"{channel.topic}: t_ns {obs.get('t_ns')!r} != log time "
                           f"{message.log_time}")
            if message.publish_time != message.log_time:
                fail(path, f"{channel.topic}: publish time {message.publish_time} != log time "
                           f"{message.log_time}")
            if obs.get("robot") != robot:
                fail(path, f"{channel.topic}: message of robot {obs.get('robot')!r}")
            counts[robot] += 1
        for record in reader.iter_metadata():
            if record.name != "jointplan.task":
                continue
            text = record.metadata.get("json")
            if text is None:
                fail(path, "jointplan.task metadata has no 'json' key")
            saved = record.metadata.get("crc32")
            if saved is not None and int(saved, 16) != zlib.crc32(text.encode()):
                fail(path, "jointplan.task metadata fails its CRC")
            try:
                task = json.loads(text)
            except ValueError as e:
                fail(path, f"jointplan.task metadata is not JSON: {e}")
            missing = {"base", "search", "destination", "bounds"} - set(task)
            if missing:
                fail(path, f"jointplan.task lacks {sorted(missing)}")
    if "rows" in expect and sum(counts.values()) != expect["rows"]:
        fail(path, f"{sum(counts.values())} messages, expected {expect['rows']}")
    if "robots" in expect:
        want = {str(k): int(v) for k, v in expect["robots"].items()}
        if dict(counts) != want:
            fail(path, f"messages per robot {dict(sorted(counts.items()))}, expected "
                       f"{dict(sorted(want.items()))}")
    per_robot = ", ".join(f"{r}={n}" for r, n in sorted(counts.items())) or "no messages"
    return (f"mcap     {sum(counts.values())} messages ({per_robot}), "
            f"profile {header.profile!r}")


def check_table(path, schema, rows, expect, kind):
    import pyarrow as pa

    metadata = schema.metadata or {}
    if VERSION_KEY not in metadata:
        fail(path, f"schema metadata lacks {VERSION_KEY.decode()} "
                   f"(keys: {sorted(k.decode() for k in metadata)})")
    record = metadata.get(RECORD_KEY, b"?").decode()
    names = schema.names
    if "t_ns" not in names and record != "plan_step":
        fail(path, f"no t_ns column (columns: {names})")
    for field in schema:
        if field.name.endswith("_ns") and field.type != pa.int64():
            fail(path, f"column {field.name} is {field.type}, expected int64")
    if "rows" in expect and rows != expect["rows"]:
        fail(path, f"{rows} rows, expected {expect['rows']}")
    version = metadata[VERSION_KEY].decode()
    return f"{kind:<8} {rows} rows of {record}, schema version {version}"


def check_ipc(path, expect):
    import pyarrow.ipc

    with pyarrow.ipc.open_file(path) as reader:
        rows = sum(reader.get_batch(i).num_rows for i in range(reader.num_record_batches))
        return check_table(path, reader.schema, rows, expect, "arrow")


def check_parquet(path, expect):
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    return check_table(path, table.schema, table.num_rows, expect, "parquet")


def main(argv):
    if len(argv) != 2:
        print("usage: check_outputs.py DIR", file=sys.stderr)
        return 2
    root = Path(argv[1])
    if not root.is_dir():
        print(f"{root}: not a directory", file=sys.stderr)
        return 2
    expected = {}
    expected_path = root / "expected.json"
    if expected_path.exists():
        try:
            expected = json.loads(expected_path.read_text())
        except ValueError as e:
            print(f"{expected_path}: not JSON: {e}", file=sys.stderr)
            return 1
    files = sorted(p for p in root.iterdir()
                   if p.is_file() and p.suffix.lower() in MCAP_EXT | IPC_EXT | PARQUET_EXT)
    try:
        for name in expected:
            if not (root / name).is_file():
                fail(root / name, "listed in expected.json but missing")
        if not files:
            fail(root, "no .mcap, .arrow, .ipc, .feather or .parquet files")
        for path in files:
            expect = expected.get(path.name, {})
            ext = path.suffix.lower()
            try:
                if ext in MCAP_EXT:
                    line = check_mcap(path, expect)
                elif ext in IPC_EXT:
                    line = check_ipc(path, expect)
                else:
                    line = check_parquet(path, expect)
            except CheckError:
                raise
            except Exception as e:  # a reader refusing the file is a failure too
                fail(path, f"unreadable: {type(e).__name__}: {e}")
            print(f"ok  {path.name:<28} {line}")
    except CheckError as e:
        print(f"FAIL {e}", file=sys.stderr)
        return 1
    print(f"all {len(files)} files in {root} pass")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
