"""`python -m ldvrl_bench.cli`: the same as the `ldvrl-bench` command (reproduce runs its items this way)."""

from ldvrl_bench.cli import main

main()
