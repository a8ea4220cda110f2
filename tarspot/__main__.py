"""``python -m tarspot`` runs the command-line interface."""

from tarspot.cli.main import main

if __name__ == "__main__":
    main()
