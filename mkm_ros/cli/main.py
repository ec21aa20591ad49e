"""`mkm`: the offline bench. One small module per verb; the work is done by the core."""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

from mkm_ros import __version__
from mkm_ros.errors import InputError

VERBS = {
    'simulate': 'simulate the chain and write per-mass states to CSV',
    'fit': 'fit k and c to crash data with PSO',
    'compare': 'score a logged MCAP run against crash data',
    'recover': 'copy what is readable of an unfinalised MCAP recording into a new file',
    'diagnose': 'find the effect the linear chain lacks from the fit residual',
    'study': "repeat the paper's PSO parameter study over seeds (Dask)",
    'campaign': 'fit many crash-data files (Dask)',
}


class UsageError(InputError):
    """A command-line mistake argparse found (unknown option, a value of the wrong type)."""


class Parser(argparse.ArgumentParser):
    """argparse with errors in the house format: one `mkm: error:` line, exit 2."""

    def error(self, message):
        if message.startswith('argument '):  # 'argument --particles: invalid int value: ...'
            message = message[len('argument '):]
        raise UsageError(f'{message} (see {self.prog} --help)')


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """Build the `mkm` parser; only the chosen verb's module is imported (fast, isolated)."""
    parser = Parser(prog='mkm', description='Multiple Kelvin Model crash bench')
    parser.add_argument('--version', action='version', version=f'mkm_ros {__version__}')
    sub = parser.add_subparsers(dest='verb', metavar='VERB')
    sub.required = True
    for name, help_text in VERBS.items():
        p = sub.add_parser(name, help=help_text)
        if name == verb:
            module = importlib.import_module(f'mkm_ros.cli.{name}')
            p.description = module.__doc__
            p.formatter_class = argparse.RawDescriptionHelpFormatter
            module.add_arguments(p)
            p.set_defaults(run=module.run)
    return parser


def _warning_line(message, category, filename, lineno, file=None, line=None):
    print(f'mkm: warning: {message}', file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Run `mkm ARGV`; returns the exit status (2: a bad input, one `mkm: error:` line)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    verb = next((a for a in argv if not a.startswith('-')), None)
    warnings.showwarning = _warning_line
    try:
        args = build_parser(verb if verb in VERBS else None).parse_args(argv)
        _no_empty_paths(args, verb)
        return int(args.run(args) or 0)
    except InputError as exc:
        print(f'mkm: error: {_one_line(exc)}', file=sys.stderr)
        return 2
    except OSError as exc:  # an input or output the user named, failing outside a reader
        if isinstance(exc, BrokenPipeError):  # `mkm ... | head`: the reader left, stop quietly
            sys.stdout = open(os.devnull, 'w')
            return 1
        where = exc.filename if exc.filename is not None else 'I/O'
        print(f'mkm: error: {where}: {exc.strerror or exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('mkm: interrupted', file=sys.stderr)
        return 130


PATH_OPTIONS = ('acd', 'config', 'csv', 'json', 'out', 'plots', 'report', 'parameters',
                'mcap')


POSITIONAL = {'compare': {'mcap': 'RUN.mcap'}, 'recover': {'mcap': 'IN.mcap', 'out': 'OUT.mcap'}}


def _no_empty_paths(args, verb: str | None) -> None:
    """Refuse an empty file or folder name (an unset shell variable): no silent default."""
    for dest in PATH_OPTIONS:
        if getattr(args, dest, None) == '':
            option = POSITIONAL.get(verb, {}).get(dest, f'--{dest}')
            raise InputError(f'{option}: empty file name; give one, or leave the option out '
                             'for its default')


def _one_line(exc: Exception) -> str:
    return ' '.join(str(exc).split()) or type(exc).__name__


if __name__ == '__main__':
    sys.exit(main())
