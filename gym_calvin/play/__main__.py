"""`python -m gym_calvin.play`: the same command as `calvin-play-data`."""

from gym_calvin.play.cli import main

main()
