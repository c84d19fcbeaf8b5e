"""Follows a session's live events over HTTP and plots its image error and depth
estimates (with matplotlib, if it is installed; otherwise prints them).

    python plot_events.py SESSION [--http http://127.0.0.1:8700] [--steps 200] [--out plot.png]
"""

import argparse

import servo_client

args = argparse.ArgumentParser()
args.add_argument("session")
args.add_argument("--http", default="http://127.0.0.1:8700")
args.add_argument("--steps", type=int, default=200)
args.add_argument("--out", default="events.png")
a = args.parse_args()

client = servo_client.Client.http(a.http)
seqs, errors, depths = [], [], []
for event in client.events(a.session):
    if event.name == "deleted":
        break
    if event.name != "step":
        continue
    result = event.data["result"]
    if result["status"] == "rejected":
        continue
    seqs.append(result["seq"])
    # No point in view: no image error (null), a gap in the plot.
    errors.append(result["image_error"]["rms_px"] if result["image_error"] else float("nan"))
    depths.append(result["depths"])
    if len(seqs) == a.steps:
        break

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    for s, e, d in zip(seqs, errors, depths):
        print(s, f"{e:.3f} px", d)
else:
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True)
    top.semilogy(seqs, errors)
    top.set_ylabel("image error, px rms")
    bottom.plot(seqs, depths)
    bottom.set_ylabel("depth estimates, m")
    bottom.set_xlabel("seq")
    fig.savefig(a.out)
    print(f"{len(seqs)} steps of {a.session} plotted in {a.out}")
