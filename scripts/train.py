#!/usr/bin/env python
"""Train an SB3 agent on a platoon scenario (see ``platoon_env.cli.train``; ``--help``)."""

from platoon_env.cli.train import train_main

if __name__ == "__main__":
    raise SystemExit(train_main())
