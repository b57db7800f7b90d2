"""Embedded data shipped with the package: the anny body bank (NOTICE), marker layouts, reference statistics."""
