"""`calvin-convert` (gym_calvin.data.cli), runnable from a checkout: the same command and flags."""

from gym_calvin.data.cli import main

if __name__ == "__main__":
    main()
