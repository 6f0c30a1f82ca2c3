"""`python -m gym_calvin.data`: the same command as `calvin-convert`."""

from gym_calvin.data.cli import main

main()
