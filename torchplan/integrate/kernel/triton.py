"""Placeholder."""
def triton_available():
    return False
