"""SIGKILL `mkm fit` while it works and writes: no partial or 0-byte output, ever (issue 8).
A short loop here; benchmarks/sigkill_fit.py runs the long one for the README's figures."""
from durability import OUTPUTS, complete, complete_png, kill_loop


def test_sigkill_never_leaves_a_partial_output(tmp_path):
    tally = kill_loop(tmp_path, kills=4)  # two at random moments, two inside the commit
    assert tally.damaged == [], tally.lines()
    assert tally.kills == 4
    assert all(complete(tmp_path / n) for n in OUTPUTS)


def test_the_png_check_sees_a_truncated_file():
    png = (b'\x89PNG\r\n\x1a\n' + b'\x00\x00\x00\x01IHDR' + b'x' + b'CRC!'
           + b'\x00\x00\x00\x00IEND' + b'CRC!')
    assert complete_png(png) and not complete_png(png[:-3]) and not complete_png(b'')
