"""The `make bench` suite (see run.py). Not part of the installed package."""
