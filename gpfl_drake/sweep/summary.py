"""Summaries of a sweep's rows: failure rates with Wilson intervals, steady-state errors, tables, boxplots.

A *group* is one controller (with its kernel) in one experiment at one setting (robot, training
amplitude, torque noise, ω, mismatch scenario); its runs are the reference and training seeds. Per group:
the failure rate ``k/n`` with its 95 % Wilson score interval, and the median and interquartile
range of the steady-state error (max |e| for t > the transient, worst joint, degrees) of the runs
that track (a failed run's "steady state" is the arm at a joint limit); an infinite error is a value
like any other (the quartiles it reaches are infinite, and the table counts such runs). Tasks that
raised, and rows that cannot be summarized, are counted apart (``errors``), never as runs. Setting columns appear only when the rows vary in them;
the exact baseline has no training setting and FF-PD no ω ("–").
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gpfl_drake.app.controllers import EXPERIMENTS
from gpfl_drake.gp_model import FILE_KERNELS
from gpfl_drake.plotting import figure, save
from gpfl_drake.sweep.spec import CONTROLLERS

Z95 = 1.959963984540054
#: Setting columns: name → (heading, how a row's config gives it).
SETTINGS = {
    "robot": ("robot", lambda c: ((c.get("plant") or {}).get("robot") or {}).get("name")),
    "amplitude": ("training amplitude [rad]", lambda c: (c["learning"] or {}).get("amplitude")),
    "torque_noise": ("torque noise [N·m]", lambda c: (c["learning"] or {}).get("torque_noise_std")),
    "omega": ("ω", lambda c: c["omega"]),
    "mismatch": ("mismatch", lambda c: c["mismatch"]),
}
_SEEDS = {"train_seed": ("train seed", lambda c: (c["learning"] or {}).get("train_seed")),
          "reference_seed": ("reference seed", lambda c: c["reference_seed"])}


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a rate ``k/n`` (95 % by default); ``(0, 1)`` for ``n = 0``."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _value(v) -> str:
    return "–" if v is None else v if isinstance(v, str) else f"{v:g}"


def _varying(rows, columns) -> list[str]:
    """The columns whose values (other than None) differ among ``rows``."""
    return [name for name, (_, get) in columns.items() if len({get(r["config"]) for r in rows} - {None}) > 1]


def _key(row, names, columns=SETTINGS):
    return tuple(columns[n][1](row["config"]) for n in names)


def _order(value) -> tuple:
    """A sort key for setting values, None first."""
    return (value is not None, value if value is not None else 0)


def _row_order(row) -> tuple:
    """Experiments, controllers and kernels in the library's order (whatever order the rows arrived in)."""
    c = row["config"]
    return (list(EXPERIMENTS).index(c["experiment"]), CONTROLLERS.index(c["controller"]),
            -1 if c["kernel"] is None else list(FILE_KERNELS).index(c["kernel"]))


def _experiments(rows) -> list[str]:
    return [e for e in EXPERIMENTS if any(r["config"]["experiment"] == e for r in rows)]


def groups(rows) -> dict:
    """``{(experiment, label, *settings): rows}`` by experiment, controller, kernel and setting; the
    settings are those of :func:`_varying`."""
    names = _varying(rows, SETTINGS)
    out = {}
    for row in sorted(rows, key=lambda r: (_row_order(r), tuple(map(_order, _key(r, names))))):
        out.setdefault((row["config"]["experiment"], row["label"], *_key(row, names)), []).append(row)
    return out


def quantile(values, q: float) -> float:
    """The ``q`` quantile of ``values`` by linear interpolation between order statistics (numpy's
    default method, for values that may be infinite), with infinite values as limits: between a finite value and infinity it is infinite,
    between two equal infinities that infinity (where numpy's arithmetic gives NaN)."""
    v = np.sort(np.asarray(values, dtype=float))
    h = (v.size - 1) * q
    k = int(math.floor(h))
    a, b, frac = v[k], v[min(k + 1, v.size - 1)], h - k
    if frac == 0 or a == b:
        return float(a)
    return float(a + (b - a) * frac)


def group_stats(rows) -> dict:
    """Runs, failures, Wilson interval and steady-state error quartiles [deg] of one group's rows
    (``infinite``: how many of the runs that track have an infinite steady-state error)."""
    ok = [r for r in rows if r["status"] == "ok"]
    failed = sum(r["metrics"]["failed"] for r in ok)
    steady = np.array([r["metrics"]["worst_max_error_after_deg"] for r in ok if not r["metrics"]["failed"]
                       and r["metrics"]["worst_max_error_after_deg"] is not None], dtype=float)
    if not steady.size:
        quartiles = None
    elif np.all(np.isfinite(steady)):
        quartiles = np.percentile(steady, [25, 50, 75]).tolist()
    else:
        quartiles = [quantile(steady, q) for q in (0.25, 0.5, 0.75)]
    return {"runs": len(ok), "failed": failed, "rate": failed / len(ok) if ok else None, "wilson95": wilson(failed, len(ok)),
            "tracking": int(steady.size), "infinite": int(np.isinf(steady).sum()), "steady_deg_q1_median_q3": quartiles,
            "errors": len(rows) - len(ok)}


def paired_agreement(rows, a: str, b: str, tol_deg: float = 1e-3) -> tuple[int, int]:
    """``(agree, pairs)``: of the runs of labels ``a`` and ``b`` at the same experiment, seeds and
    settings, how many agree (both track, steady-state errors within ``tol_deg``, or both fail at
    the same plant step)."""
    def key(r):
        c = dict(r["config"], controller=None, kernel=None)
        return json.dumps(c, sort_keys=True)

    theirs = {key(r): r for r in rows if r["label"] == b and r["status"] == "ok"}
    agree = pairs = 0
    for r in rows:
        other = theirs.get(key(r)) if r["label"] == a and r["status"] == "ok" else None
        if other is None:
            continue
        pairs += 1
        m, n = r["metrics"], other["metrics"]
        if m["failed"] or n["failed"]:
            agree += m["failed"] == n["failed"] and m["failure_time"] == n["failure_time"]
        else:
            agree += abs(m["worst_max_error_after_deg"] - n["worst_max_error_after_deg"]) <= tol_deg
    return agree, pairs


def rates_table(rows) -> str:
    """The markdown table of every group: failures, rate with its 95 % Wilson interval, steady-state error."""
    names = _varying(rows, SETTINGS)
    transient = next((r["config"]["transient"] for r in rows), 1.0)
    head = ["experiment", "controller", *[SETTINGS[n][0] for n in names], "failed",
            "failure rate [95 % CI]", f"max \\|e\\|, t > {transient:g} s [deg]: median (IQR), runs that track", "errors"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (experiment, label, *setting), members in groups(rows).items():
        s = group_stats(members)
        rate = "–" if s["rate"] is None else f"{s['rate']:.2f} [{s['wilson95'][0]:.2f}, {s['wilson95'][1]:.2f}]"
        q = s["steady_deg_q1_median_q3"]
        steady = "–" if q is None else f"{q[1]:.3f} ({q[0]:.3f}–{q[2]:.3f}), n = {s['tracking']}"
        if s["infinite"]:
            steady += f", {s['infinite']} infinite"
        cells = [experiment, label, *map(_value, setting), f"{s['failed']}/{s['runs']}", rate, steady, str(s["errors"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def seed_cell(rows_by_experiment: dict) -> str:
    """One per-seed cell in the format of docs/results.md: ``"0.117°"`` when it tracks in every
    experiment, ``"fails 1.43 s / 0.25 s"`` when it fails in every one, else per experiment
    ``"tracks (0.079°)"`` or ``"fails 0.34 s"``, joined by ``" / "``."""
    parts, steady, failures = [], [], []
    for row in rows_by_experiment.values():
        if row is None or row["status"] != "ok":
            parts.append("error" if row is not None else "not run")
            continue
        m = row["metrics"]
        late = m["worst_max_error_after_deg"]
        parts.append(f"fails {m['failure_time']:.2f} s" if m["failed"] else f"tracks ({_degrees(late)})")
        (failures if m["failed"] else steady).append(f"{m['failure_time']:.2f} s" if m["failed"] else _degrees(late))
    if len(steady) == len(parts):
        return " / ".join(dict.fromkeys(steady))
    if len(failures) == len(parts):
        return "fails " + " / ".join(failures)
    return " / ".join(parts)


def _degrees(value) -> str:
    return "–" if value is None else f"{value:.3f}°"


def per_seed_table(rows) -> str:
    """One line per setting, training seed and reference seed; one column per controller (docs/results.md's layout)."""
    columns = {**SETTINGS, **_SEEDS}
    names = _varying(rows, SETTINGS) + list(_SEEDS)
    experiments = _experiments(rows)
    labels = list(dict.fromkeys(r["label"] for r in sorted(rows, key=_row_order)))
    richest = max(sum(v is not None for v in _key(r, names, columns)) for r in rows)
    keys = sorted(dict.fromkeys(_key(r, names, columns) for r in rows if sum(v is not None for v in _key(r, names, columns)) == richest),
                  key=lambda k: tuple(map(_order, k)))
    index = {}
    for r in rows:
        index.setdefault((r["label"], r["config"]["experiment"]), []).append((_key(r, names, columns), r))

    def match(label, experiment, key):
        for theirs, r in index.get((label, experiment), []):
            if all(a is None or a == b for a, b in zip(theirs, key)):
                return r
        return None

    head = [columns[n][0] for n in names] + labels
    lines = [f"Each cell: {' / '.join(experiments)}: failure time, or max |e| for t > transient when it tracks in all.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in keys:
        cells = [seed_cell({e: match(label, e, key) for e in experiments}) for label in labels]
        lines.append("| " + " | ".join([*map(_value, key), *cells]) + " |")
    return "\n".join(lines)


def boxplot(rows, experiment: str, path) -> Path:
    """Per group of ``experiment``, the steady-state error of every run (log scale; failed runs in red)."""
    members = {k: v for k, v in groups(rows).items() if k[0] == experiment}
    fig, ax = figure(figsize=(max(6.0, 1.1 * len(members) + 2), 4.5))
    names = []
    for x, (key, group) in enumerate(members.items(), start=1):
        ok = [r["metrics"] for r in group if r["status"] == "ok"]
        values = np.array([np.inf if m["worst_max_error_after_deg"] is None else m["worst_max_error_after_deg"] for m in ok], dtype=float)
        finite = values[np.isfinite(values)]
        if finite.size:
            ax.boxplot([finite], positions=[x], widths=0.6, showfliers=False)
        failed = np.array([m["failed"] for m in ok], dtype=bool)
        jitter = np.random.default_rng(x).uniform(-0.15, 0.15, values.size)  # seeded: the same figure every time
        for mask, colour in ((~failed, "C0"), (failed, "C3")):
            shown = mask & np.isfinite(values)
            ax.plot(x + jitter[shown], values[shown], ".", color=colour, alpha=0.6)
        names.append("\n".join([key[1], *(_value(v) for v in key[2:])]))
    bound = next((r["metrics"]["failure_bound"] for r in rows if r["status"] == "ok"), None)
    if bound is not None:
        ax.axhline(np.degrees(bound), color="C3", ls="--", lw=1, label=f"failure bound ({np.degrees(bound):.1f}°)")
        ax.legend(loc="center left")
    ax.set_xticks(range(1, len(names) + 1), names, fontsize=8)
    ax.set_xlabel("; ".join(["controller", *(SETTINGS[n][0] for n in _varying(rows, SETTINGS))]))
    ax.set_yscale("log")
    ax.set_ylabel("max |e| after the transient [deg], worst joint")
    ax.set_title(f"{experiment}: one point per run (red: failed)")
    ax.grid(alpha=0.3, which="both", axis="y")
    return save(fig, path)


def _json_safe(value):
    """``value`` with every non-finite float as the string ``"inf"``, ``"-inf"`` or ``"nan"`` (JSON has no such numbers)."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_summary(rows, folder, title: str, description: str = "") -> dict:
    """``summary.md`` (both tables), ``summary.json`` (group statistics; a non-finite number as the
    string ``"inf"``) and ``boxplot_<experiment>.png`` in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    experiments = _experiments(rows)
    figures = {e: boxplot(rows, e, folder / f"boxplot_{e}.png") for e in experiments}
    text = [f"# Sweep {title}", "", description, "", rates_table(rows), "", "## Per seed", "", per_seed_table(rows), ""]
    text += [f"![{e}]({p.name})" for e, p in figures.items()]
    (folder / "summary.md").write_text("\n".join(text) + "\n")
    names = _varying(rows, SETTINGS)
    stats = [{"experiment": k[0], "controller": k[1], "setting": dict(zip(names, k[2:])), **group_stats(v)} for k, v in groups(rows).items()]
    (folder / "summary.json").write_text(json.dumps(_json_safe(stats), indent=1, allow_nan=False) + "\n")
    return {"markdown": folder / "summary.md", "json": folder / "summary.json", "figures": figures}
