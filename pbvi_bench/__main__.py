"""`python -m pbvi_bench` is the `pbvi-bench` command."""

from pbvi_bench.cli import main

main()
