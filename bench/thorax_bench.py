"""Thorax benchmark: milliseconds per ``advance`` for the whole model while it breathes.

Runs each pattern for a few breaths at 60 Hz frames and reports the median and the 95th percentile of
the wall-clock time per frame, with the element counts of every soft body. The forced vital capacity runs
one whole manoeuvre, and its frames below FRC are reported again on their own: only there do the chest
wall and the bronchi press into the heart (``anatomy.heart_dent``), the heaviest breathing the model does.
Then holds the breath at a few poses and reports the same for two seconds of frames after each
``set_inspiration``, with how many frames passed before the held pose was left alone
(``anatomy.thorax.HELD_STEADY_M``).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from . import environment

#: (pattern, seconds of breathing; the quick run takes at most 4 s of each).
PATTERNS = (("quiet", 12.0), ("deep", 12.0), ("tachypnoea", 12.0), ("cheyne_stokes", 12.0),
            ("forced_vital_capacity", 15.5))
#: Held poses: (label, style parameters of the quiet pattern, fraction of the inspiratory capacity). The
#: first needs the fold guards' wider smoothing, the slowest frame the model has.
HOLDS = (("held f=-0.274, all diaphragm", {"ribcage_share": 0.0}, -0.274),
         ("held f=0.5, upright", {}, 0.5),
         ("held TLC, upright", {}, 1.0))


def main(quick: bool = False) -> dict:
    from anatomy import build_thorax
    from server.native_threads import use_one_blas_thread

    # As the viewer runs it: BLAS on one thread (server/native_threads.py says why).
    use_one_blas_thread()

    start = time.perf_counter()
    thorax = build_thorax(progress=lambda message, fraction: print(f"  {message} ({fraction:.0%})",
                                                                   file=sys.stderr, flush=True))
    build_s = time.perf_counter() - start
    counts = {
        "lungs": thorax.lungs.body.n_elements,
        "diaphragm": thorax.diaphragm.body.n_elements,
        "cartilages": thorax.cartilages.body.n_elements,
        "intercostal_vertices": sum(len(thorax.organs[i].vertices) for i in thorax.sheets.ids),
        "heart_vertices": len(thorax.heart.rest),
        "rigid_organs": len(thorax.rigid_ids),
    }
    dt = 1.0 / 60.0
    rows = []
    for name, seconds in PATTERNS:
        thorax.set_pattern(name)
        samples, below_frc = [], []
        for _ in range(int(min(seconds, 4.0) / dt if quick else seconds / dt)):
            t0 = time.perf_counter()
            thorax.advance(dt)
            samples.append(time.perf_counter() - t0)
            below_frc.append(thorax.pattern.volume_above_frc_ml(thorax.time) < 0.0)
        # The first half second settles the rhythm.
        rows.append({"pattern": name, **_frame_times(samples[30:])})
        below = [s for s, under in zip(samples[30:], below_frc[30:]) if under]
        if below:
            rows.append({"pattern": f"{name}, below FRC", **_frame_times(below)})
    holds = []
    for label, style, fraction in HOLDS:
        thorax.set_pattern("quiet", **style)
        thorax.set_inspiration(fraction)
        samples, computed = [], []
        for _ in range(int(2.0 / dt)):
            t0 = time.perf_counter()
            thorax.advance(dt)
            samples.append(time.perf_counter() - t0)
            computed.append(not thorax.held_steady)
        left_alone = computed.index(False) + 1 if False in computed else None
        holds.append({"pose": label, "fraction": fraction, **_frame_times(samples),
                      "frames_until_left_alone": left_alone})
    result = {"environment": environment(), "build_s": build_s, "elements": counts, "patterns": rows,
              "holds": holds}
    print(f"\nthorax build: {build_s:.2f} s; elements: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print(f"{'pattern':34s} {'median ms':>10s} {'p95 ms':>8s} {'max ms':>8s} {'frames':>7s}")
    for row in rows:
        print(f"{row['pattern']:34s} {row['median_ms']:10.2f} {row['p95_ms']:8.2f} {row['max_ms']:8.2f} "
              f"{row['frames']:7d}")
    print(f"\n{'held pose':28s} {'median ms':>10s} {'p95 ms':>8s} {'max ms':>8s} {'frames':>7s} {'left alone after':>17s}")
    for row in holds:
        count = row["frames_until_left_alone"]
        after = "never" if count is None else f"{count} frame{'' if count == 1 else 's'}"
        print(f"{row['pose']:28s} {row['median_ms']:10.2f} {row['p95_ms']:8.2f} {row['max_ms']:8.2f} "
              f"{row['frames']:7d} {after:>17s}")
    return result


def _frame_times(seconds: list[float]) -> dict:
    ms = np.array(seconds) * 1e3
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "max_ms": float(ms.max()),
            "frames": int(ms.size)}
