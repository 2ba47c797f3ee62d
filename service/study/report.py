"""The report of a study: DIR/summary.md and DIR/index.html (PNGs embedded as base64, so it
opens with no network), from DIR/results.jsonl and the trajectories beside it.

Every number comes from the rows; nothing is re-run. matplotlib draws with Agg (no display).
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patches  # noqa: E402

from service.controllers.registry import REGISTRY  # noqa: E402
from service.study.disturbances import NONE_LABEL, parse  # noqa: E402
from service.study.run import RESULTS, TRAJECTORIES  # noqa: E402

WORST = 3  # worlds drawn
ACTED_M = 1e-3  # a disturbed run farther than this from the undisturbed one was acted on
REFERENCE = REGISTRY.study_reference()  # the paper's controller, compared with every other


@dataclass(frozen=True)
class Measure:
    """One distribution the report shows: its name, unit, definition and how to read a row."""

    name: str
    unit: str
    definition: str

    def of(self, row: dict) -> float | None:
        metrics, validation = row["metrics"], row["validation"] or {}
        value = {
            "time_ratio": metrics["time_ratio"],
            "held bound ratio": (metrics.get("time_bound_ratio") or {}).get("held"),
            "free bound ratio": (metrics.get("time_bound_ratio") or {}).get("free"),
            "distance ratio": metrics["distance_m"] / row["path"]["length"]
            if row["path"]["length"] > 0 else None,
            "energy": validation.get("energy_j"),
            "least clearance": validation.get("min_clearance_m"),
            "peak wheel accel": metrics["peak_wheel_accel"],
            "compute time": metrics["compute_time_s"],
        }[self.name]
        return None if value is None or not np.isfinite(value) else float(value)


MEASURES = (
    Measure("time_ratio", "", "the schedule's duration over the least time to follow the "
            "planned path exactly within the wheel speed and acceleration limits "
            "(metrics.time_ratio; 1 is the fastest possible)"),
    Measure("held bound ratio", "", "the duration over the least rest-to-rest time across the "
            "body-frame L1 displacement from start to goal at the wheel limits, obstacles "
            "ignored (metrics.time_bound_ratio.held; no held-heading motion goes below 1)"),
    Measure("free bound ratio", "", "the duration over the least rest-to-rest time across "
            "|dp| + k |dtheta| (metrics.time_bound_ratio.free; a relaxation of the turning "
            "robot, which may not be reachable)"),
    Measure("distance ratio", "", "the distance the planned motion travels over the path's "
            "length (metrics.distance_m / path.length; 1: it follows the path, a staircase is "
            "longer)"),
    Measure("energy", "J", "the actuators' mechanical work over the MuJoCo run "
            "(validation.energy_j)"),
    Measure("least clearance", "m", "the least distance between the body and any obstacle over "
            "the MuJoCo run (validation.min_clearance_m; worlds without obstacles have none)"),
    Measure("peak wheel accel", "rad/s²", "the largest wheel acceleration of the schedule "
            "(metrics.peak_wheel_accel)"),
    Measure("compute time", "s", "wall time to build the controller's schedule, planning and "
            "simulation excluded (metrics.compute_time_s; the only machine-dependent number)"),
)


def load(out: Path, cases: set[str] | None = None) -> list[dict]:
    """DIR/results.jsonl's rows, of `cases` only if given (a directory reused by a command
    with other disturbances holds rows this command did not ask for)."""
    lines = (out / RESULTS).read_text().splitlines()
    rows = [json.loads(line) for line in lines if line.strip()]
    return rows if cases is None else [r for r in rows if r["case"] in cases]


def controllers_of(rows: list[dict]) -> list[str]:
    """In the schema's order (rows come in the order cases finished)."""
    order = {name: i for i, name in enumerate(REGISTRY.names())}
    return sorted({r["controller"] for r in rows}, key=lambda n: (order.get(n, len(order)), n))


def disturbance_of(row: dict) -> str:
    """The row's disturbance label (rows of studies before disturbances: none)."""
    return row.get("disturbance", NONE_LABEL)


def disturbance_labels(rows: list[dict]) -> list[str]:
    """The study's disturbances: none first, then by kind and size."""
    def order(label: str) -> tuple:
        spec = parse(label)
        return (spec.kind != "none", spec.kind, spec.size, label)

    return sorted({disturbance_of(r) for r in rows}, key=order)


def validated(rows: list[dict]) -> list[dict]:
    return [r for r in rows if r["status"] == "ok" and r["validation"] is not None]


def _trajectory(out: Path, row: dict) -> np.ndarray | None:
    path = out / TRAJECTORIES / f"{row['case']}.npy"
    return np.load(path) if path.exists() else None


def acted(out: Path, row: dict, undisturbed: dict | None) -> bool | None:
    """Whether the disturbed run left the undisturbed one by more than ACTED_M anywhere over
    their common time (None: nothing to compare with)."""
    if undisturbed is None:
        return None
    mine, theirs = _trajectory(out, row), _trajectory(out, undisturbed)
    if mine is None or theirs is None:
        return None
    times = theirs[:, 0][theirs[:, 0] <= mine[-1, 0]]
    moved = np.hypot(np.interp(times, mine[:, 0], mine[:, 1]) - np.interp(
        times, theirs[:, 0], theirs[:, 1]), np.interp(times, mine[:, 0], mine[:, 2])
        - np.interp(times, theirs[:, 0], theirs[:, 2]))
    end = np.hypot(*(mine[-1, 1:3] - theirs[-1, 1:3]))
    return bool(max(float(np.max(moved, initial=0.0)), float(end)) > ACTED_M)


def disturbance_table(rows: list[dict], out: Path) -> tuple[list[str], list[list[str]]]:
    """Per disturbance and controller: validated cases, pass rate, how many the disturbance
    acted on (against the same world and controller undisturbed), final error, least
    clearance."""
    head = ["disturbance", "controller", "mode", "validated", "passed", "acted",
            "final error median (m)", "final error max (m)", "least clearance median (m)",
            "least clearance min (m)"]
    base = {(r["world"], r["controller"]): r for r in validated(rows)
            if disturbance_of(r) == NONE_LABEL}
    body = []
    for label in disturbance_labels(rows):
        for name in controllers_of(rows):
            mine = validated([r for r in rows if disturbance_of(r) == label
                              and r["controller"] == name])
            if not mine:
                continue
            moved = [acted(out, r, base.get((r["world"], name))) for r in mine]
            errors = np.array([r["validation"]["final_position_error_m"] for r in mine])
            clear = np.array([r["validation"]["min_clearance_m"] for r in mine
                              if r["validation"]["min_clearance_m"] is not None])
            body.append([label, name, "/".join(sorted({r["validation"]["mode"] for r in mine})),
                         str(len(mine)),
                         f"{sum(r['validation']['passed'] for r in mine) / len(mine):.0%}",
                         "-" if label == NONE_LABEL else
                         f"{sum(m is True for m in moved)}/{len(mine)}",
                         f"{np.median(errors):.4f}", f"{np.max(errors):.4f}",
                         f"{np.median(clear):.4f}" if len(clear) else "-",
                         f"{np.min(clear):.4f}" if len(clear) else "-"])
    return head, body


def pass_rates(rows: list[dict], path: Path) -> bool:
    """Pass rate against disturbance size, one panel per kind, a line per controller (the
    undisturbed runs at the size where the kind does nothing); False when no disturbance."""
    kinds = {}
    for label in disturbance_labels(rows):
        if label != NONE_LABEL:
            spec = parse(label)
            kinds.setdefault(spec.kind, []).append(spec)
    if not kinds:
        return False
    names = controllers_of(rows)
    fig, axes = plt.subplots(1, len(kinds), figsize=(5 * len(kinds), 4), squeeze=False,
                             constrained_layout=True)
    for ax, (kind, specs) in zip(axes[0], kinds.items(), strict=True):
        points = [(specs[0].undisturbed_size, NONE_LABEL)] + [(s.size, s.label) for s in specs]
        points.sort()
        for i, name in enumerate(names):
            xs, ys = [], []
            for size, label in points:
                mine = validated([r for r in rows if r["controller"] == name
                                  and disturbance_of(r) == label])
                if mine:
                    xs.append(size)
                    ys.append(sum(r["validation"]["passed"] for r in mine) / len(mine))
            modes = {r["validation"]["mode"] for r in validated(rows) if r["controller"] == name}
            ax.plot(xs, ys, marker="o", color=f"C{i}", label=f"{name} ({'/'.join(modes)})")
        ax.set_xlabel({"push": "impulse (N s)", "slip": "friction scale",
                       "payload": "payload (kg)", "wheel_noise": "wheel noise (rad/s)"}[kind])
        ax.set_ylabel("passed")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(kind)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Validation pass rate against disturbance size: open loop against closed loop")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def values(rows: list[dict], controller: str, measure: Measure) -> np.ndarray:
    got = [measure.of(r) for r in rows if r["controller"] == controller and r["status"] == "ok"]
    return np.array([v for v in got if v is not None])


def table(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Per controller: cases, validation pass rate, refusals, failures, median and p95 of each
    measure."""
    head = ["controller", "cases", "validated", "passed", "refused", "failed"]
    head += [f"{m.name} {s}" for m in MEASURES for s in ("median", "p95")]
    body = []
    for name in controllers_of(rows):
        mine = [r for r in rows if r["controller"] == name]
        checked = [r for r in mine if r["status"] == "ok" and r["validation"] is not None]
        passed = sum(r["validation"]["passed"] for r in checked)
        refusals: dict[str, int] = {}
        for r in mine:
            if r["status"] == "refused":
                refusals[r["refusal"]["code"]] = refusals.get(r["refusal"]["code"], 0) + 1
        line = [name, str(len(mine)), str(len(checked)),
                f"{passed / len(checked):.0%}" if checked else "-",
                ", ".join(f"{k} {v}" for k, v in refusals.items()) or "0",
                str(sum(r["status"] == "failed" for r in mine))]
        for m in MEASURES:
            v = values(rows, name, m)
            line += [f"{np.median(v):.4g}", f"{np.percentile(v, 95):.4g}"] if len(v) else ["-"] * 2
        body.append(line)
    return head, body


def box_plots(rows: list[dict], path: Path) -> None:
    names = controllers_of(rows)
    fig, axes = plt.subplots(2, 4, figsize=(17, 7), constrained_layout=True)
    for ax, m in zip(axes.flat, MEASURES, strict=True):
        data = [values(rows, n, m) for n in names]
        ax.boxplot([d if len(d) else [np.nan] for d in data], tick_labels=names, showfliers=True)
        ax.set_title(f"{m.name}" + (f" ({m.unit})" if m.unit else ""))
        ax.tick_params(axis="x", labelrotation=20)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Distributions per controller ({len({r['world'] for r in rows})} worlds)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def by_world(rows: list[dict], controller: str, measure: Measure) -> dict[str, float]:
    got = {r["world"]: measure.of(r) for r in rows
           if r["controller"] == controller and r["status"] == "ok"}
    return {w: v for w, v in got.items() if v is not None}


def scatter(rows: list[dict], path: Path) -> bool:
    """Per world, the decomposition's time_ratio and energy against each other controller's;
    False when there is nothing to compare."""
    others = [n for n in controllers_of(rows) if n != REFERENCE]
    shown = [MEASURES[0], MEASURES[2]]
    if REFERENCE not in controllers_of(rows) or not others:
        return False
    fig, axes = plt.subplots(len(shown), len(others), figsize=(4.2 * len(others), 7.5),
                             squeeze=False, constrained_layout=True)
    for i, m in enumerate(shown):
        ours = by_world(rows, REFERENCE, m)
        for j, other in enumerate(others):
            theirs = by_world(rows, other, m)
            common = sorted(set(ours) & set(theirs))
            ax = axes[i][j]
            x, y = [theirs[w] for w in common], [ours[w] for w in common]
            ax.scatter(x, y, s=18, alpha=0.8)
            if common:
                lo, hi = min(x + y), max(x + y)
                ax.plot([lo, hi], [lo, hi], color="grey", lw=0.8, ls="--")
            unit = f" ({m.unit})" if m.unit else ""
            ax.set_xlabel(f"{other}: {m.name}{unit}")
            ax.set_ylabel(f"{REFERENCE}: {m.name}{unit}")
            ax.grid(alpha=0.3)
    fig.suptitle("One point per world; above the dashed line the decomposition is worse")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def worst_worlds(rows: list[dict]) -> list[str]:
    """The worlds to draw: failed validations first, then the largest time_ratio of any
    controller (refused and failed cases have no trajectory to draw)."""
    score: dict[str, tuple[int, float]] = {}
    for r in rows:
        if r["status"] != "ok":
            continue
        bad = int(r["validation"] is not None and not r["validation"]["passed"])
        mine = (bad, r["metrics"]["time_ratio"])
        score[r["world"]] = max(score.get(r["world"], mine), mine)
    return sorted(score, key=score.get, reverse=True)[:WORST]


def draw_obstacle(ax, obstacle: dict) -> None:
    style = {"facecolor": "0.7", "edgecolor": "0.4"}
    if obstacle["type"] == "circle":
        ax.add_patch(patches.Circle(obstacle["center"], max(obstacle["radius"], 0.01), **style))
    elif obstacle["type"] == "rectangle":
        (x0, y0), (x1, y1) = obstacle["min"], obstacle["max"]
        ax.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, **style))
    else:
        ax.add_patch(patches.Polygon(obstacle["points"], closed=True, **style))


def draw_worst(rows: list[dict], out: Path, path: Path) -> list[str]:
    worlds = worst_worlds(rows)
    if not worlds:
        return []
    names = controllers_of(rows)
    fig, axes = plt.subplots(1, len(worlds), figsize=(5.5 * len(worlds), 5.2), squeeze=False,
                             constrained_layout=True)
    for ax, world in zip(axes[0], worlds, strict=True):
        mine = sorted((r for r in rows if r["world"] == world and r["status"] == "ok"),
                      key=lambda r: names.index(r["controller"]))
        for obstacle in mine[0]["request"].get("obstacles", []):
            draw_obstacle(ax, obstacle)
        waypoints = np.asarray(mine[0]["path"]["waypoints"])
        ax.plot(waypoints[:, 0], waypoints[:, 1], "k:", lw=1, zorder=5, label="planned path")
        for r in mine:
            trajectory = out / TRAJECTORIES / f"{r['case']}.npy"
            if trajectory.exists():
                t = np.load(trajectory)
                verdict = "passed" if r["validation"]["passed"] else "FAILED"
                ax.plot(t[:, 1], t[:, 2], lw=1.4, color=f"C{names.index(r['controller'])}",
                        label=f"{r['controller']} ({verdict}, time_ratio "
                              f"{r['metrics']['time_ratio']:.2f})")
        ax.margins(0.08)
        ax.set_aspect("equal")
        ax.set_title(world)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle("Worst worlds: each controller's MuJoCo trajectory over the planned path")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return worlds


def markdown(head: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in body])


def html_table(head: list[str], body: list[list[str]]) -> str:
    def cells(tag: str, r: list[str]) -> str:
        return "".join(f"<{tag}>{html.escape(c)}</{tag}>" for c in r)

    return ("<table><tr>" + cells("th", head) + "</tr>"
            + "".join("<tr>" + cells("td", r) + "</tr>" for r in body) + "</table>")


def write(out: Path, cases: set[str] | None = None) -> list[Path]:
    """Write summary.md, index.html and their PNGs into `out` for `cases` (default: every
    row); returns the PNGs."""
    everything = load(out, cases)
    rows = [r for r in everything if disturbance_of(r) == NONE_LABEL]  # the undisturbed runs
    head, body = table(rows)
    figures = [(out / "distributions.png", "Distributions per controller")]
    box_plots(rows, figures[0][0])
    if scatter(rows, out / "scatter.png"):
        figures.append((out / "scatter.png", f"{REFERENCE} against each controller, per world"))
    worst = draw_worst(rows, out, out / "worst.png")
    if worst:
        figures.append((out / "worst.png", "Worst worlds: " + ", ".join(worst)))
    tables = [(head, body)]
    labels = disturbance_labels(everything)
    if labels != [NONE_LABEL]:
        tables.append(disturbance_table(everything, out))
        if pass_rates(everything, out / "disturbances.png"):
            figures.append((out / "disturbances.png", "Pass rate against disturbance size"))
    definitions = [f"- **{m.name}**" + (f" ({m.unit})" if m.unit else "") + f": {m.definition}"
                   for m in MEASURES]
    intro = (f"{len({r['world'] for r in rows})} worlds, {len(rows)} undisturbed cases (world x "
             f"controller) in the first table; disturbances: {', '.join(labels)}. passed: share "
             "of the validated cases whose MuJoCo run passed every tolerance; refused: the "
             "pipeline's domain refusals by code; failed: cases whose worker died twice or that "
             "raised. Under disturbances (second table, if any), acted counts the runs that "
             f"left the undisturbed run of the same world and controller by more than "
             f"{ACTED_M * 1000:g} mm.")
    (out / "summary.md").write_text("\n\n".join([
        "# Study summary", intro, *(markdown(h, b) for h, b in tables), "## Definitions",
        "\n".join(definitions),
        "## Figures", "\n".join(f"![{t}]({p.name})" for p, t in figures)]) + "\n")
    images = "".join(
        f"<h2>{html.escape(t)}</h2><img alt='{html.escape(t)}' src='data:image/png;base64,"
        f"{base64.b64encode(p.read_bytes()).decode()}'>" for p, t in figures)
    items = "".join(f"<li><b>{html.escape(m.name)}</b>: {html.escape(m.definition)}</li>"
                    for m in MEASURES)
    (out / "index.html").write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>mecaplan study</title>"
        "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px}img{max-width:100%}"
        "</style></head><body><h1>mecaplan study</h1>"
        f"<p>{html.escape(intro)}</p>{''.join(html_table(h, b) for h, b in tables)}"
        f"<h2>Definitions</h2><ul>{items}"
        f"</ul>{images}</body></html>\n")
    return [p for p, _ in figures]
