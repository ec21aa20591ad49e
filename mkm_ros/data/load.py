"""Crash data from any supported source: dispatch by file type, and the files a load reads.

Formats: ACD CSV (mkm_ros.data.acd) and NHTSA EV5 ASCII X-Y (mkm_ros.data.ev5). The two
readers do not know each other; this module is the only one that knows both.
"""
from pathlib import Path

from mkm_ros.data import ev5
from mkm_ros.data.acd import AcdData, read_acd_csv
from mkm_ros.errors import InputError


def bundled_acd_path() -> Path:
    """Path of the bundled NHTSA test 10146 EV5 header (channel files next to it)."""
    return Path(__file__).resolve().parent / 'nhtsa_v10146' / 'v10146.EV5'


def load_acd(path=None) -> AcdData:
    """Load a crash pulse.

    None -> bundled NHTSA 10146; a .csv -> ACD CSV; a .EV5 file or a folder holding one ->
    NHTSA EV5 (see mkm_ros.data.ev5.ev5_to_acd).
    """
    if path is None:
        return ev5.ev5_to_acd(ev5.read_ev5(bundled_acd_path()))
    path = Path(path)
    if path.suffix.lower() == '.csv':
        return read_acd_csv(path)
    if path.is_dir() or path.suffix.lower() == '.ev5':
        return ev5.ev5_to_acd(ev5.read_ev5(path))
    if not path.exists():
        raise InputError(f'{path}: file not found')
    raise InputError(f'{path}: unknown crash-data format (expected a .csv file, a .EV5 file '
                     'or a folder holding one)')


def input_files(path=None) -> list[Path]:
    """Return the files load_acd(path) may read (a command's outputs must not replace them).

    A CSV: itself. An EV5 header (or its folder): the header and every file beside it with
    the header's stem (the channel files `<test>.NNN`). A path that cannot be resolved to
    files is returned as given, so it is still protected by name.
    """
    path = bundled_acd_path() if path is None else Path(path)
    if path.suffix.lower() == '.csv' or not (path.is_dir() or path.suffix.lower() == '.ev5'):
        return [path]
    try:
        header = ev5.find_ev5(path)
    except InputError:
        return [path]
    stem = header.stem.lower()
    try:
        beside = [p for p in header.parent.iterdir() if p.stem.lower() == stem]
    except OSError:
        beside = []
    return sorted(set([header] + beside))
