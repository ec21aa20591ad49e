"""Reporting: progress lines, text summaries, plots and the one path every output file takes."""
