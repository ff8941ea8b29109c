"""``python -m sb3_branching {train,enjoy,report}`` (see :mod:`sb3_branching.zoo.cli`)."""

from sb3_branching.zoo.cli import main

if __name__ == "__main__":
    main()
