"""An independent client of `jointplan serve`, with the Python eclipse-zenoh package.

    live_client.py publish ENDPOINT FLEET TRIAL.mcap SPEED
        plays the observations of an MCAP file (read with the Python `mcap` package)
        onto the network, observation by observation, one publisher and liveliness
        token per robot, at SPEED event seconds per wall second.
    live_client.py watch ENDPOINT FLEET DELAY OUT.json
        joins after DELAY seconds: subscribes to the revisions, queries the snapshot,
        applies every later revision in `seq` order until the server says the run is
        complete, and writes the plan's steps to OUT.json.
    live_client.py compare OUT.json PLAN.json
        the late client's steps equal those of the server's plan.json.
"""
import json
import sys
import threading
import time

import zenoh


def session(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def wait_for_server(s, fleet, within=30.0):
    deadline = time.time() + within
    while time.time() < deadline:
        for reply in s.get(f"jointplan/{fleet}/plan/snapshot", timeout=0.5):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.1)
    raise SystemExit(f"no jointplan serve for fleet {fleet} answered")


def publish(endpoint, fleet, path, speed):
    from mcap.reader import make_reader

    messages = []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic.startswith("/robots/") and channel.topic.endswith("/observation"):
                body = json.loads(message.data)
                messages.append((body["t_ns"], body["robot"], bytes(message.data)))
    messages.sort(key=lambda m: m[0])
    s = session(endpoint)
    wait_for_server(s, fleet)
    robots = sorted({m[1] for m in messages})
    pubs = {
        r: s.declare_publisher(
            f"jointplan/{fleet}/robots/{r}/observation",
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        for r in robots
    }
    tokens = [s.liveliness().declare_token(f"jointplan/{fleet}/robots/{r}") for r in robots]
    time.sleep(0.2)
    t0, w0 = messages[0][0], time.time()
    for t_ns, robot, data in messages:
        due = (t_ns - t0) * 1e-9 / speed
        lag = due - (time.time() - w0)
        if lag > 0:
            time.sleep(lag)
        pubs[robot].put(data)
    time.sleep(0.3)
    for t in tokens:
        t.undeclare()
    time.sleep(0.2)
    s.close()
    print(f"python publisher: {len(messages)} observations of {len(robots)} robots")


def step_key(step):
    return json.dumps(step, sort_keys=True)


def apply(steps, revision):
    for r in revision["retracted"]:
        key = step_key(r)
        for i, s in enumerate(steps):
            if step_key(s) == key:
                del steps[i]
                break
        else:
            raise SystemExit(f"revision {revision['seq']} retracts a step the plan lacks")
    steps.extend(revision["added"])


def watch(endpoint, fleet, delay, out):
    time.sleep(delay)
    s = session(endpoint)
    heard, lock = [], threading.Lock()
    end = {}

    def on_revision(sample):
        with lock:
            heard.append(json.loads(sample.payload.to_bytes()))

    def on_progress(sample):
        p = json.loads(sample.payload.to_bytes())
        if p.get("complete"):
            with lock:
                end["seq"] = p["seq"]

    subs = [
        s.declare_subscriber(f"jointplan/{fleet}/plan/revisions", on_revision),
        s.declare_subscriber(f"jointplan/{fleet}/plan/progress", on_progress),
    ]
    snap = wait_for_server(s, fleet)
    steps, seq = list(snap["plan"]["steps"]), snap["seq"]
    joined = seq
    pending = {}
    deadline = time.time() + 120
    while not snap.get("complete"):
        with lock:
            for r in heard:
                if r["seq"] > seq:
                    pending[r["seq"]] = r
            heard.clear()
            done_at = end.get("seq")
        while seq + 1 in pending:
            apply(steps, pending.pop(seq + 1))
            seq += 1
        if done_at is not None and seq >= done_at:
            break
        if time.time() > deadline:
            raise SystemExit(f"python watcher: stuck at seq {seq} (pending {sorted(pending)[:5]})")
        time.sleep(0.02)
    for sub in subs:
        sub.undeclare()
    s.close()
    with open(out, "w") as f:
        json.dump({"joined_at_seq": joined, "seq": seq, "steps": steps}, f)
    print(f"python watcher: joined at seq {joined}, ended at seq {seq}, {len(steps)} steps")


def compare(out, plan):
    mine = json.load(open(out))
    theirs = json.load(open(plan))
    a = sorted(step_key(s) for s in mine["steps"])
    b = sorted(step_key(s) for s in theirs["steps"])
    if a != b:
        raise SystemExit(
            f"the late Python client's plan ({len(a)} steps) differs from serve's plan.json ({len(b)} steps)"
        )
    if mine["joined_at_seq"] == 0:
        raise SystemExit("the Python watcher joined before any revision: not a late joiner")
    print(f"late Python client (joined at seq {mine['joined_at_seq']}) = serve's plan.json ({len(b)} steps)")


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "publish":
        publish(args[0], args[1], args[2], float(args[3]))
    elif cmd == "watch":
        watch(args[0], args[1], float(args[2]), args[3])
    elif cmd == "compare":
        compare(args[0], args[1])
    else:
        raise SystemExit(__doc__)
