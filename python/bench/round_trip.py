"""One step's round trip over zenoh (JSON, lock step), in one run, three ways: this package,
the Rust client (`servo-bench client-steps`, twice: the second row is the machine's own
spread), and eclipse-zenoh's Python package with Python's json, as a Python user would write
it by hand. Blocks of each alternate, so that the machine's drift falls on all alike. Needs `pip install eclipse-zenoh` and release
builds of servo-server and servo-bench:

    cargo build --release -p servo-server -p servo-bench
    python python/bench/round_trip.py --target target/release [--samples 2000] [--rounds 5]
"""

import argparse
import json
import math
import os
import queue
import socket
import subprocess
import threading
import time

import numpy as np
import zenoh

import servo_client


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scene(shift):
    """The 12 points of servo-bench's measurement (bench/src/main.rs, `scene`)."""
    out = []
    for i in range(12):
        a = i * math.tau / 12
        r = 0.08 if i % 2 == 0 else 0.05
        z = 0.4 + 0.04 * ((i % 3) - 1.0)
        out.append([800.0 * (r * math.cos(a) + shift) / z + 320.0, 800.0 * (r * math.sin(a)) / z + 240.0])
    return out


def config(id):
    """servo-bench's session (bench/src/main.rs, `session_config`)."""
    return {"id": id, "camera": {"fx": 800.0, "fy": 800.0, "cx": 320.0, "cy": 240.0}, "points": 12,
            "setpoint": scene(0.0), "watchdog": 5.0, "history": 16}


def measurement_points(seq):
    return scene(0.01 + 0.0005 * (seq % 2))


def package_block(client, id, samples):
    client.configure(id, config(id))
    points = [np.array(measurement_points(s)) for s in (0, 1)]
    out = []
    for k in range(samples + samples // 10):
        t = time.perf_counter()
        client.step(id, points[k % 2], seq=k, timeout=2.0)
        if k >= samples // 10:
            out.append((time.perf_counter() - t) * 1e6)
    return out


def raw_zenoh_block(session, service, id, samples):
    """What a Python user writes with eclipse-zenoh alone: the measurement put as JSON on
    the features key, the result read as JSON off the twist key."""
    reply = session.get(f"servo/sessions/{id}/config", payload=json.dumps(config(id)))
    for r in reply:
        if r.ok is None:
            raise RuntimeError(f"configuring {id}: {r.err.payload.to_string()}")
    results = queue.Queue()
    sub = session.declare_subscriber(f"servo/sessions/{id}/twist",
                                     lambda s: results.put(s.payload.to_bytes()))
    pub = session.declare_publisher(f"servo/sessions/{id}/features", express=True,
                                    priority=zenoh.Priority.REAL_TIME,
                                    congestion_control=zenoh.CongestionControl.DROP)
    out = []
    try:
        for k in range(samples + samples // 10):
            m = {"seq": k, "points": measurement_points(k)}
            t = time.perf_counter()
            pub.put(json.dumps(m))
            while True:
                result = json.loads(results.get(timeout=2.0))
                if result.get("seq") == k:
                    break
            if k >= samples // 10:
                out.append((time.perf_counter() - t) * 1e6)
    finally:
        pub.undeclare()
        sub.undeclare()
    return out


def rust_block(bench, service, id, samples):
    out = subprocess.run([bench, "client-steps", "--connect", service, "--id", id, "--samples", str(samples)],
                         capture_output=True, text=True, timeout=600, check=True)
    return json.loads(out.stdout)["round_trips_us"]


def percentiles(values):
    v = np.array(values)
    return {"p50": np.percentile(v, 50), "p99": np.percentile(v, 99), "p99.9": np.percentile(v, 99.9), "max": v.max()}


def main():
    args = argparse.ArgumentParser()
    args.add_argument("--target", default="target/release", help="where servo-server and servo-bench are")
    args.add_argument("--samples", type=int, default=2000, help="round trips of each way in all")
    args.add_argument("--rounds", type=int, default=20)
    args.add_argument("--json", help="also write the results here")
    a = args.parse_args()
    zp, hp = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zp}"
    server = subprocess.Popen(
        [os.path.join(a.target, "servo-server"), "--http-listen", f"127.0.0.1:{hp}", "--zenoh-listen", endpoint,
         "--multicast-scouting", "false", "--no-store"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "RUST_LOG": "error"})
    try:
        ready = threading.Event()
        threading.Thread(target=lambda: [ready.set() for line in server.stdout if "ready" in line],
                         daemon=True).start()
        if not ready.wait(30):
            raise RuntimeError("servo-server did not start")
        client = servo_client.Client.zenoh([endpoint])
        zconf = zenoh.Config()
        zconf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        zconf.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(zconf)
        block = max(a.samples // a.rounds, 20)
        rows = {"servo_client (this package)": [], "Rust client (servo-client)": [],
                "Rust client again, a session of its own (the machine's spread)": [],
                "eclipse-zenoh + json, by hand": []}
        bench = os.path.join(a.target, "servo-bench")
        for r in range(a.rounds):
            ways = [
                ("servo_client (this package)", lambda: package_block(client, "py-package", block)),
                ("Rust client (servo-client)", lambda: rust_block(bench, endpoint, "py-rust", block)),
                ("Rust client again, a session of its own (the machine's spread)",
                 lambda: rust_block(bench, endpoint, "py-rust-again", block)),
                ("eclipse-zenoh + json, by hand", lambda: raw_zenoh_block(session, endpoint, "py-raw", block)),
            ]
            for name, run in ways[r % 4:] + ways[:r % 4]:
                rows[name].extend(run())
        client.close()
        session.close()
    finally:
        server.kill()
        server.wait()
    # Against both Rust rows together: the two alone differ by the machine's spread.
    rust = percentiles(rows["Rust client (servo-client)"]
                       + rows["Rust client again, a session of its own (the machine's spread)"])
    print(f"one step's round trip over zenoh, JSON, lock step, {a.rounds} rounds of {block} each way, microseconds:")
    print("| client | p50 | p99 | p99.9 | max | p50 / p99 against both Rust rows |")
    print("| --- | --- | --- | --- | --- | --- |")
    results = {}
    for name, values in rows.items():
        p = percentiles(values)
        results[name] = p
        print(f"| {name} | {p['p50']:.0f} | {p['p99']:.0f} | {p['p99.9']:.0f} | {p['max']:.0f} | "
              f"{p['p50'] / rust['p50']:.2f} / {p['p99'] / rust['p99']:.2f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
