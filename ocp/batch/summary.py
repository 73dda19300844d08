"""The batch summary: ``OUT/batch.json``, the printed table, the overview picture, the best start.

Groups are the cases of a batch (a scenario file or one sweep case); a group of
K starts keeps its best start (lowest objective φ among the finished ones) and
reports the spread of φ over the starts: min, median, max and
(max − min) / |min|, the relative spread.
"""

from __future__ import annotations

import json
import time

import numpy as np
from matplotlib.figure import Figure

from .._files import atomic_path, atomic_write, to_json

__all__ = ["groups", "summary", "write_summary", "table", "plot_overview", "ok"]

#: Statuses that are not a finished solve.
_BAD = ("FAILED", "CANCELLED")


def ok(record: dict) -> bool:
    """True if the record is a finished solve with a finite objective."""
    return record.get("status") not in _BAD and np.isfinite(record.get("objective", np.nan))


def groups(records: list[dict]) -> dict[str, dict]:
    """{group: {"tasks", "best", "starts", "finished", "objective": {min, median, max, relative_spread}}}."""
    out: dict[str, dict] = {}
    for record in records:
        out.setdefault(record["group"], {"tasks": []})["tasks"].append(record["task"])
    by_task = {r["task"]: r for r in records}
    for group in out.values():
        done = [by_task[t] for t in group["tasks"] if ok(by_task[t])]
        group["starts"] = len(group["tasks"])
        group["finished"] = len(done)
        group["best"] = min(done, key=lambda r: r["objective"])["task"] if done else None
        if done:
            phi = np.array([r["objective"] for r in done])
            low = float(phi.min())
            group["objective"] = {"min": low, "median": float(np.median(phi)), "max": float(phi.max()),
                                  "relative_spread": float((phi.max() - low) / abs(low)) if low else 0.0}
    return out


def summary(records: list[dict], *, interrupted: bool = False, wall_time: float = 0.0, where: str = "") -> dict:
    """The JSON document of ``batch.json``: every task's record, the groups, the counts."""
    best = {g["best"] for g in groups(records).values() if g["best"]}
    tasks = [dict(r, best=r["task"] in best) for r in records]
    counts = {"tasks": len(records), "finished": sum(ok(r) for r in records),
              "failed": sum(r.get("status") == "FAILED" for r in records),
              "cancelled": sum(r.get("status") == "CANCELLED" for r in records),
              "skipped": sum(bool(r.get("skipped")) for r in records)}
    return {"format": "keyframe-ocp-batch", "version": 1,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "where": where,
            "interrupted": interrupted, "wall_time": wall_time, "counts": counts,
            "groups": groups(records), "tasks": tasks}


def write_summary(doc: dict, path) -> None:
    """Write the summary document atomically as JSON."""
    with atomic_write(path, "w") as f:
        f.write(json.dumps(to_json(doc, unknown="str"), indent=1, allow_nan=False))


def table(records: list[dict]) -> str:
    """The end-of-batch table: one row per task (best start starred), then the spread of each multi-start."""
    info = groups(records)
    best = {g["best"] for g in info.values()}
    rows = [("task", "status", "iters", "wall [s]", "objective", "keyframe errors [m]", "note")]
    for r in records:
        note = _short(r.get("error", "")) if r.get("status") in _BAD else ""
        note = note or ("skipped (verified)" if r.get("skipped") else "")
        mark = " *" if r["task"] in best and info[r["group"]]["starts"] > 1 else ""
        finished = ok(r)
        rows.append((r["task"] + mark, r.get("status", "?"), str(r.get("iterations", "")) if finished else "",
                     f"{r['wall_time']:.2f}" if finished else "", f"{r['objective']:.6g}" if finished else "",
                     " ".join(f"{e:.3g}" for e in r.get("keyframe_errors", ())) if finished else "", note))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i in (0, 1, 5, 6) else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths)))
             .rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    multi = [(name, g) for name, g in info.items() if g["starts"] > 1]
    if multi:
        lines.append("")
        lines.append("multi-start (* best start): objective over the finished starts")
        for name, g in multi:
            if "objective" in g:
                o = g["objective"]
                lines.append(f"  {name}: {g['finished']}/{g['starts']} finished, min {o['min']:.6g}, "
                             f"median {o['median']:.6g}, max {o['max']:.6g}, spread {100 * o['relative_spread']:.2g} %")
            else:
                lines.append(f"  {name}: no start finished")
    return "\n".join(lines)


def _short(text: str, n: int = 100) -> str:
    return text if len(text) <= n else text[:n - 3] + "..."


def plot_overview(records: list[dict], path=None):
    """The overview picture: objective φ (top) and keyframe errors (bottom) per task.

    Each finished task is a bar of φ and a column of its keyframe errors [m] (one
    dot per keyframe, the largest joined by a line); the best start of each
    multi-start group is drawn in red with a star; failed or cancelled tasks are
    grey crosses. Returns the figure; writes it to ``path`` (PNG) if given.
    """
    info = groups(records)
    best = {g["best"] for name, g in info.items() if g["starts"] > 1}
    n = len(records)
    fig = Figure(figsize=(max(6.0, 0.45 * n + 2.5), 6.0))
    ax_phi, ax_err = fig.subplots(2, 1, sharex=True)
    xs = np.arange(n)
    finite = [r["objective"] for r in records if ok(r)]
    floor = min(finite) / 3 if finite and min(finite) > 0 else 1e-12
    for i, r in enumerate(records):
        if not ok(r):
            label = "failed or cancelled" if not any(not ok(q) for q in records[:i]) else None
            ax_phi.plot(i, floor, "x", color="0.5", ms=8, label=label)
            ax_err.plot(i, 0.5, "x", color="0.5", ms=8, transform=ax_err.get_xaxis_transform())
            continue
        color = "tab:red" if r["task"] in best else "tab:blue"
        ax_phi.bar(i, r["objective"], color=color, width=0.7)
        if r["task"] in best:
            ax_phi.plot(i, r["objective"] * 1.25, "*", color="tab:red", ms=10)
        errors = np.asarray(r.get("keyframe_errors", ()), float)
        if errors.size:
            ax_err.plot(np.full(errors.size, i), errors, ".", color=color, ms=5)
    top = [max(r["keyframe_errors"]) for r in records if ok(r) and r.get("keyframe_errors")]
    if top:
        ax_err.plot([i for i, r in enumerate(records) if ok(r) and r.get("keyframe_errors")], top, "-",
                    color="0.6", lw=0.8, zorder=0, label="largest keyframe error")
        ax_err.legend(fontsize=7, loc="best", framealpha=0.9)
    if finite and min(finite) > 0:
        ax_phi.set_yscale("log")
        ax_phi.set_ylim(floor / 1.5, max(finite) * 2.0)
    errs = [e for r in records if ok(r) for e in r.get("keyframe_errors", ())]
    if errs and min(errs) > 0:
        ax_err.set_yscale("log")
    if any(not ok(r) for r in records):
        ax_phi.legend(fontsize=7, loc="best", framealpha=0.9)
    ax_phi.set_ylabel("objective φ")
    ax_err.set_ylabel("keyframe errors [m]")
    title = f"batch of {n} tasks: {sum(ok(r) for r in records)} finished"
    if best:
        title += " (red star: best start of its scenario)"
    ax_phi.set_title(title, fontsize=9)
    ax_err.set_xticks(xs)
    ax_err.set_xticklabels([r["task"] for r in records], rotation=60, ha="right", fontsize=7)
    for ax in (ax_phi, ax_err):
        ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    if path is not None:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    return fig
