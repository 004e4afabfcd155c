"""Code that several test modules share. Test modules import it (``from helpers.streams import
stream_run``), never each other (tests/project/test_test_imports.py)."""
