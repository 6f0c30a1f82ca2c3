"""`calvin-play-data` (gym_calvin.play.cli), runnable from a checkout: the same command and flags."""

from gym_calvin.play.cli import main

if __name__ == "__main__":
    main()
