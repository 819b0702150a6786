"""Test-wide settings: hypothesis runs derandomised (same examples every run, no
example database) and without per-example deadlines, so a property test cannot
flake on a loaded machine or pass on one run and fail on the next."""

from hypothesis import settings

settings.register_profile("cellbot", derandomize=True, database=None, deadline=None, print_blob=True)
settings.load_profile("cellbot")
