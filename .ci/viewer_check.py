#!/usr/bin/env python3
"""Checks jointplan's live viewers with clients jointplan did not write.

  viewer_check.py page --url URL --chrome PATH --robots N --screenshot OUT.png
      Headless Chromium, driven over the DevTools protocol: opens the plan page while
      a trial plays, waits until it shows every robot and at least one coalition,
      opens a second page late, waits until the plan is quiet, and checks that the
      steps both pages show equal /plan.json. Saves a screenshot.

  viewer_check.py foxglove --url WS_URL --plan PLAN_JSON_URL
      A Foxglove WebSocket client (Python `websockets`, subprotocol foxglove.sdk.v1)
      that subscribes late to /jointplan/plan_step: it gets the current steps first,
      then new ones, and ends with the steps of /plan.json.

  viewer_check.py unauthorized --http URL --ws WS_URL
      Requests without the token get 401 on both listeners.
"""

import argparse
import base64
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request

from websockets.sync.client import connect


def fetch_json(url, timeout=5):
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.load(r)


def wait_for(what, check, timeout, every=0.25):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(every)
    sys.exit(f"timed out after {timeout} s waiting for {what}")


def plan_url(page_url):
    u = urllib.parse.urlsplit(page_url)
    return urllib.parse.urlunsplit((u.scheme, u.netloc, "/plan.json", u.query, ""))


def step_rows(steps):
    """Steps as (robot, start ms, end ms, action, joint): the page holds times as
    JavaScript numbers, exact to well under a millisecond."""
    return sorted(
        (s["robot"], round(s["start_ns"] / 1e6), round(s["end_ns"] / 1e6), s["action"],
         ",".join(s.get("joint_with") or []))
        for s in steps
    )


class Cdp:
    """The Chrome DevTools protocol over its WebSocket."""

    def __init__(self, ws):
        self.ws = ws
        self.next_id = 0
        self.exceptions = []

    def call(self, method, params=None, session=None):
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        self.ws.send(json.dumps(msg))
        while True:
            r = json.loads(self.ws.recv(timeout=60))
            if r.get("method") == "Runtime.exceptionThrown":
                self.exceptions.append(r["params"]["exceptionDetails"])
            if r.get("id") == self.next_id:
                if "error" in r:
                    raise RuntimeError(f"{method}: {r['error']}")
                return r["result"]

    def open(self, url):
        target = self.call("Target.createTarget", {"url": url})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        self.call("Runtime.enable", session=session)
        self.call("Emulation.setDeviceMetricsOverride",
                  {"width": 1400, "height": 560, "deviceScaleFactor": 1, "mobile": False},
                  session)
        return session

    def eval(self, session, expression):
        r = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True},
                      session)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails']}")
        return r["result"].get("value")


def launch(chrome, profile):
    proc = subprocess.Popen(
        [chrome, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        # Its own process group: its helpers are stopped with it (see `stop`).
        start_new_session=True)
    port_file = os.path.join(profile, "DevToolsActivePort")

    def ready():
        if proc.poll() is not None:
            sys.exit(f"chromium exited with {proc.returncode}")
        try:
            with open(port_file) as f:
                lines = f.read().split()
            return lines if len(lines) >= 2 else None
        except FileNotFoundError:
            return None

    port, path = wait_for("chromium's DevTools port", ready, 60)
    return proc, f"ws://127.0.0.1:{port}{path}"


PAGE_STATE = """(() => {
  if (!document.getElementById('conn') || !document.body) return null;
  const d = document.body.dataset;
  const steps = [...document.querySelectorAll('rect.step')].map(r => ({
    robot: r.dataset.robot, start_ns: Number(r.dataset.start), end_ns: Number(r.dataset.end),
    action: r.dataset.action, joint_with: r.dataset.joint ? r.dataset.joint.split(',') : []}));
  return {seq: Number(d.seq), robots: Number(d.robots), coalitions: Number(d.coalitions),
          steps: steps, conn: document.getElementById('conn').textContent};
})()"""


def check_page(args):
    plan = plan_url(args.url)
    wait_for("the server's /plan.json", lambda: _try(lambda: fetch_json(plan)), 60)
    # Chromium's helpers may still write into the profile as it is removed: a scratch
    # directory whose removal need not be complete.
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        proc, ws_url = launch(args.chrome, profile)
        try:
            with connect(ws_url, max_size=None, open_timeout=30) as ws:
                check_pages(args, plan, Cdp(ws))
        finally:
            stop(proc)


def stop(proc):
    """Stops chromium and every helper process it started (its process group)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=30)
            break
        except subprocess.TimeoutExpired:
            continue
    # The group's other members, should any outlive the browser.
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def check_pages(args, plan, cdp):
    first = cdp.open(args.url)
    t0 = time.monotonic()

    def shows_all():
        s = cdp.eval(first, PAGE_STATE)
        return s if s and s["robots"] >= args.robots and s["coalitions"] >= 1 else None

    s = wait_for(f"the page to show {args.robots} robots and a coalition", shows_all, 180)
    print(f"page: {s['robots']} robots, {s['coalitions']} coalition(s), revision {s['seq']}, "
          f"after {time.monotonic() - t0:.1f} s ({s['conn']})")
    late = cdp.open(args.url)

    # Quiet: /plan.json's seq unchanged for 3 s, and both pages at that seq.
    last = {"seq": None, "since": time.monotonic(), "said": time.monotonic()}

    def quiet():
        seq = fetch_json(plan)["seq"]
        a, b = cdp.eval(first, PAGE_STATE), cdp.eval(late, PAGE_STATE)
        if time.monotonic() - last["said"] > 10:
            last["said"] = time.monotonic()
            print(f"  /plan.json at revision {seq}; pages at "
                  f"{a and a['seq']} ({a and a['conn']}), {b and b['seq']} ({b and b['conn']})",
                  flush=True)
        if seq != last["seq"]:
            last.update(seq=seq, since=time.monotonic())
            return None
        if time.monotonic() - last["since"] < 3 or not a or not b:
            return None
        return (seq, a, b) if a["seq"] == seq and b["seq"] == seq else None

    seq, a, b = wait_for("the plan to be quiet and both pages at its revision", quiet, 240)
    snap = fetch_json(plan)
    if snap["seq"] != seq:
        sys.exit("the plan moved while it was compared")
    want = step_rows(snap["plan"]["steps"])
    for name, state in (("first", a), ("late", b)):
        got = step_rows(state["steps"])
        if got != want:
            print(f"{name} page: {len(got)} steps, /plan.json: {len(want)}")
            for row in sorted(set(got) ^ set(want))[:10]:
                print("  differs:", row)
            sys.exit(f"the {name} page does not show /plan.json's steps")
    # A tab in the background does not paint: bring the first page to the front.
    cdp.call("Page.bringToFront", session=first)
    shot = cdp.call("Page.captureScreenshot", {"format": "png"}, first)
    with open(args.screenshot, "wb") as f:
        f.write(base64.b64decode(shot["data"]))
    if cdp.exceptions:
        sys.exit(f"the page threw: {cdp.exceptions[:3]}")
    print(f"page: both pages show /plan.json at revision {seq} ({len(want)} steps, "
          f"{len(snap['plan']['coalitions'])} coalitions); screenshot {args.screenshot}")


def _try(f):
    try:
        return f()
    except (urllib.error.URLError, ConnectionError, OSError, ValueError):
        return None


def check_foxglove(args):
    wait_for("a plan with steps", lambda: _try(lambda: fetch_json(args.plan)["plan"]["steps"]), 120)
    before = fetch_json(args.plan)
    with connect(args.url, subprotocols=["foxglove.sdk.v1"], max_size=None, open_timeout=30) as ws:
        follow_steps(args, before, ws)


def follow_steps(args, before, ws):
    channels = {}
    deadline = time.monotonic() + 10
    while "/jointplan/plan_step" not in channels and time.monotonic() < deadline:
        msg = ws.recv(timeout=10)
        if isinstance(msg, str):
            m = json.loads(msg)
            if m.get("op") == "advertise":
                channels.update({c["topic"]: c for c in m["channels"]})
    for topic in ("/jointplan/plan_step", "/jointplan/plan", "/jointplan/scene", "/jointplan/task"):
        if topic not in channels:
            sys.exit(f"{topic} is not advertised (got {sorted(channels)})")
    if channels["/jointplan/plan_step"]["schemaName"] != "jointplan.PlanStep":
        sys.exit("plan_step's schema is not jointplan.PlanStep")
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": 3, "channelId": channels["/jointplan/plan_step"]["id"]}]}))
    held = {}
    first_seq = None
    burst = 0
    quiet_since = time.monotonic()
    last_seq = None
    while True:
        try:
            msg = ws.recv(timeout=1)
        except TimeoutError:
            msg = None
        if msg is None or isinstance(msg, str):
            seq = fetch_json(args.plan)["seq"]
            if seq != last_seq:
                last_seq, quiet_since = seq, time.monotonic()
            elif time.monotonic() - quiet_since > 3:
                break
            continue
        if msg[0] != 1:
            continue
        sub, _log_time = struct.unpack_from("<IQ", msg, 1)
        if sub != 3:
            sys.exit(f"message for subscription {sub}")
        step = json.loads(msg[13:])
        seq = step.pop("seq")
        retracted = step.pop("retracted")
        if first_seq is None:
            first_seq = seq
            if seq < before["seq"]:
                sys.exit(f"the first step is of revision {seq}, older than the plan's {before['seq']}")
        if seq == first_seq and not retracted:
            burst += 1
        key = json.dumps(step, sort_keys=True)
        if retracted:
            held.pop(key, None)
        else:
            held[key] = step
    snap = fetch_json(args.plan)
    got, want = step_rows(held.values()), step_rows(snap["plan"]["steps"])
    if got != want:
        for row in sorted(set(got) ^ set(want))[:10]:
            print("  differs:", row)
        sys.exit(f"the Foxglove client holds {len(got)} steps, /plan.json {len(want)}")
    print(f"foxglove: subscribed at revision {before['seq']} ({len(before['plan']['steps'])} steps); "
          f"first the {burst} current steps of revision {first_seq}, then the rest; "
          f"ends with /plan.json's {len(want)} steps at revision {snap['seq']}")


def check_unauthorized(args):
    try:
        urllib.request.urlopen(args.http, timeout=5)
        sys.exit(f"{args.http} answered without the token")
    except urllib.error.HTTPError as e:
        if e.code != 401:
            sys.exit(f"{args.http}: {e.code}, not 401")
    try:
        connect(args.ws, subprotocols=["foxglove.sdk.v1"], open_timeout=10).close()
        sys.exit(f"{args.ws} accepted a client without the token")
    except Exception as e:  # websockets raises InvalidStatus with the response
        status = getattr(getattr(e, "response", None), "status_code", None)
        if status != 401:
            sys.exit(f"{args.ws}: {e!r}, not 401")
    print("unauthorized: 401 from the page and from the Foxglove server without the token")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    page = sub.add_parser("page")
    page.add_argument("--url", required=True)
    page.add_argument("--chrome", required=True)
    page.add_argument("--robots", type=int, required=True)
    page.add_argument("--screenshot", required=True)
    fox = sub.add_parser("foxglove")
    fox.add_argument("--url", required=True)
    fox.add_argument("--plan", required=True)
    un = sub.add_parser("unauthorized")
    un.add_argument("--http", required=True)
    un.add_argument("--ws", required=True)
    args = p.parse_args()
    {"page": check_page, "foxglove": check_foxglove, "unauthorized": check_unauthorized}[args.cmd](args)


if __name__ == "__main__":
    main()
