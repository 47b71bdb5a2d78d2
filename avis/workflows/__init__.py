"""Workflows: the multi-step jobs a user runs against a daemon and its recordings, as library
code (the command line only parses arguments and prints what these return).

``commissioning``: excite, identify, update, redesign, check, swap in, verify, report.
"""
