"""`make bench`: accuracy and speed figures of the stack, each next to its target and a baseline
measured in the same run (these machines are noisy: compare ratios, not absolute times).

  python -m tests.bench [--quick] [--only GROUP ...]

Every module in tests/bench with a NAME and a run(quick) is a group; they run in ORDER, then any
others alphabetically.
"""
import argparse
import importlib
import pkgutil
import sys

ORDER = ("speed", "rover", "heli", "coop", "recording", "xplane")


def groups():
    found = {}
    for info in pkgutil.iter_modules(__path__ if "__path__" in globals() else
                                     [__file__.rsplit("/", 1)[0]]):
        if info.name in ("harness", "__main__"):
            continue
        module = importlib.import_module(f"tests.bench.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "run"):
            found[module.NAME] = module
    return [found[n] for n in ORDER if n in found] + [found[n] for n in sorted(found) if n not in ORDER]


def main(argv=None):
    available = groups()
    ap = argparse.ArgumentParser(prog="python -m tests.bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer seeds and shorter runs")
    ap.add_argument("--only", nargs="+", choices=[g.NAME for g in available], help="run these groups")
    args = ap.parse_args(argv)
    failures = 0
    for group in available:
        if args.only and group.NAME not in args.only:
            continue
        failures += group.run(quick=args.quick)
    print(f"\nbench: {failures} figure(s) outside target" if failures else "\nbench: all figures within target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
