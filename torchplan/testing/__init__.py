"""Test support: fault injection for the reliability tests (``faults``)."""
