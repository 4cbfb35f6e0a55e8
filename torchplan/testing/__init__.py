"""Test support: fault injection for the reliability tests (``faults``), problems with known solutions (``problems``)."""
