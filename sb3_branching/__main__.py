"""``python -m sb3_branching {train,enjoy,report}`` (see :mod:`sb3_branching.cli`)."""

from sb3_branching.cli import main

if __name__ == "__main__":
    main()
