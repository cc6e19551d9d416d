"""`python -m feltcli` is the same CLI as `felt` (also what `torchrun -m feltcli` runs)."""

from feltcli.cli import main

if __name__ == "__main__":
    main()
