"""The ``localmap`` command: the tools a user runs (demo, viewer, snapshot, status, ...).

The services themselves live in ``scanner_service`` and ``mapper_service``; shared code in
``common``.
"""
