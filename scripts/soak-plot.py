"""The soak's plot: four panels sharing the time axis (minutes)."""

import csv
import sys

import matplotlib.pyplot as plt


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def main(stem):
    minutes = rows(f"{stem}-minutes.csv")
    samples = rows(f"{stem}-samples.csv")
    m = [int(r["minute"]) + 0.5 for r in minutes]
    t = [float(r["t_s"]) / 60.0 for r in samples]
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    ax[0].plot(m, [float(r["p50_ms"]) for r in minutes], label="p50")
    ax[0].plot(m, [float(r["p99_ms"]) for r in minutes], label="p99")
    ax[0].set_ylabel("latency (ms)")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, [float(r["rss_mib"]) for r in samples])
    ax[1].set_ylabel("RSS (MiB)")
    ax[1].set_ylim(bottom=0)
    ax[2].plot(t, [int(r["fds"]) for r in samples], label="open fds")
    ax[2].plot(t, [int(r["threads"]) for r in samples], label="threads")
    ax[2].set_ylabel("count")
    ax[2].set_ylim(bottom=0)
    ax[2].legend(loc="upper right")
    ax[3].plot(t, [int(r["series"]) for r in samples])
    ax[3].set_ylabel("metrics series")
    ax[3].set_ylim(bottom=0)
    ax[3].set_xlabel("minutes since the soak's traffic started")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"DroneDAR soak: {stem.rsplit('/', 1)[-1]}")
    fig.tight_layout()
    fig.savefig(f"{stem}.png", dpi=90)
    print(f"soak-plot: wrote {stem}.png")


if __name__ == "__main__":
    main(sys.argv[1])
