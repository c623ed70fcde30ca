"""Full fault campaign: every injectable fault x every motion mode, on the real simulator.

Prints the Markdown table that goes into docs/reliability.md (fault, mode, outcome, measured
reaction time, stated bound, peak true tension, recovery, verdict) and exits non-zero if any
case violates its stated outcome. Lock-step on a virtual clock: reaction times are the
control system's, not the host's.

    .venv/bin/python benchmarks/fault_campaign.py [--faults a,b] [--modes x,y] [--seed N]
    .venv/bin/python benchmarks/fault_campaign.py --contact   # contact during each motion mode
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from faults.campaign import FAULTS, MODES, Outcome, campaign_config, expected, run_case
from faults.contact_rows import CONTACT_MODES, run_contact_case


def contact_rows(seed: int) -> int:
    """The "contact during each motion mode" rows (tests/faults/contact_rows.py)."""
    print(
        "| mode | guard | lowest true gap mm | deepest mm | touched | peak true tension N | "
        "guard stopped | safe stop | verdict |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    failed = 0
    t0 = time.perf_counter()
    for mode in CONTACT_MODES:
        for guarded in (True, False):
            out = run_contact_case(mode, guarded=guarded, seed=seed)
            failed += not out.ok
            print(out.row(), flush=True)
    print(f"\n{2 * len(CONTACT_MODES)} rows, {failed} failed, {time.perf_counter() - t0:.0f} s")
    return 1 if failed else 0


def _names(text: str | None, allowed: dict, what: str) -> list[str]:
    if not text:
        return list(allowed)
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in allowed]
    if bad:
        raise SystemExit(f"{what} = {bad[0]!r}: allowed {', '.join(allowed)}")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", help="comma-separated subset of: " + ", ".join(FAULTS))
    ap.add_argument("--modes", help="comma-separated subset of: " + ", ".join(MODES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--contact", action="store_true", help="the contact-during-each-mode rows")
    args = ap.parse_args(argv)
    if args.contact:
        return contact_rows(args.seed)
    faults = _names(args.faults, FAULTS, "fault")
    modes = _names(args.modes, MODES, "mode")
    config = campaign_config()
    print(
        "| fault | mode | outcome | reaction ms | bound ms | peak true tension N | "
        "recovered | verdict |"
    )
    print("|---|---|---|---|---|---|---|---|")
    outcomes: list[Outcome] = []
    t0 = time.perf_counter()
    for f in faults:
        for m in modes:
            o = run_case(f, m, seed=args.seed, config=config)
            outcomes.append(o)
            print(o.row(), flush=True)
    print()
    print("Per fault (stated outcome, bound basis, measured reaction over modes):")
    for f in faults:
        rows = [o for o in outcomes if o.fault == f]
        exp = expected(f, modes[0], config)
        times = [o.reaction_ms for o in rows if o.stopped]
        fig = (
            f"median {statistics.median(times):.1f} ms, max {max(times):.1f} ms"
            if times
            else "no stop"
        )
        print(f"- {f}: {exp.cause.value if exp.cause else 'ride through'}; {exp.basis}; {fig}")
    failed = [o for o in outcomes if not o.ok]
    print()
    print(
        f"{len(outcomes)} cases, {len(outcomes) - len(failed)} ok, {len(failed)} failed, "
        f"{time.perf_counter() - t0:.0f} s (lock-step: the figures do not depend on the host)"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
