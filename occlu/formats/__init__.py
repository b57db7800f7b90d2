

def load_capture(path, **kwargs):
    """Read one marker capture (reader chosen by extension); see :func:`occlu.formats.capture.load_capture`."""
    from occlu.formats.capture import load_capture as _load

    return _load(path, **kwargs)
