"""Placeholder."""
def triton_available():
    return False
def triton_importable():
    return False
