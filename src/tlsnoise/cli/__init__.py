"""The ``tlsnoise`` command line: thin wrappers over the library."""
