"""SIGKILL durability of `mkm fit`: the figures of the README's "Reliability and security".

Kills it at random moments (N times) and checks that every output is the complete old file
or the complete new one.

    .venv/bin/python benchmarks/sigkill_fit.py [--kills 200] [--seed 8]
"""
import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'test'))
from durability import kill_loop  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--kills', type=int, default=200)
    p.add_argument('--seed', type=int, default=8)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tally = kill_loop(Path(tmp), args.kills, args.seed)
    print('\n'.join(tally.lines()))
    for k, name, why in tally.damaged:
        print(f'  kill {k}: {name} {why}')
    return 1 if tally.damaged else 0


if __name__ == '__main__':
    sys.exit(main())
