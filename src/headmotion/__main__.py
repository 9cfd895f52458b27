"""``python -m headmotion``."""

from headmotion.cli import main

main()
