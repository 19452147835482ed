"""Phase screens read from files (``atmosphere.screen_file``): the formats allowed, their
shape checks, and loading.
"""

from __future__ import annotations

from os import PathLike

import numpy as np


def _screen_allowed(min_shape: tuple[int, int]) -> str:
    return (
        f"a .npy file holding a real, finite, 2-D float array of at least "
        f"{tuple(min_shape)} (rows, cols), phase in radians for r0 = 1 pixel"
    )


def _file_start(head: bytes) -> str:
    """What the first bytes of a file that is not a .npy file look like."""
    if not head:
        return "it is empty"
    try:
        text = head.decode("ascii")
    except UnicodeDecodeError:
        return f"its first bytes are {head!r}"
    if all(c.isprintable() or c.isspace() for c in text):
        return f"it is text starting {text!r}"
    return f"its first bytes are {head!r}"


def screen_file_shape(path: str | PathLike, min_shape: tuple[int, int]) -> tuple[int, int]:
    """Shape of a user phase screen, from the header of its ``.npy`` file only.

    Checks what :func:`load_screen` needs without reading the data: a NumPy ``.npy``
    file (not text, pickle or ``.npz``), a real floating-point dtype, two dimensions of
    at least ``min_shape``, and as many data bytes as the header announces. Whether the
    values are finite is checked by :func:`load_screen`.

    Parameters
    ----------
    path : str or path-like
        ``.npy`` file.
    min_shape : tuple of int
        Smallest allowed ``(rows, cols)``.

    Returns
    -------
    tuple of int
        ``(rows, cols)`` of the stored array.

    Raises
    ------
    ValueError
        Naming the file, what it is and what is expected.
    """
    name, allowed = str(path), _screen_allowed(min_shape)
    fmt = np.lib.format
    try:
        with open(path, "rb") as handle:
            head = handle.read(16)
            handle.seek(0)
            try:
                version = fmt.read_magic(handle)
            except ValueError:
                raise ValueError(
                    f"screen file {name!r} is not a NumPy .npy file ({_file_start(head)}); "
                    f"expected {allowed}"
                ) from None
            try:
                if version == (1, 0):
                    shape, _, dtype = fmt.read_array_header_1_0(handle)
                elif version in ((2, 0), (3, 0)):
                    shape, _, dtype = fmt.read_array_header_2_0(handle)
                else:
                    raise ValueError(f"unknown .npy format version {version}")
            except ValueError as err:
                raise ValueError(
                    f"screen file {name!r} has a damaged .npy header ({err}); expected {allowed}"
                ) from None
            data_start = handle.tell()
            size = handle.seek(0, 2)
    except FileNotFoundError:
        raise ValueError(f"screen file {name!r} does not exist; expected {allowed}") from None
    except OSError as err:
        raise ValueError(
            f"screen file {name!r} could not be read ({err.strerror or err}); expected {allowed}"
        ) from None
    if dtype.hasobject:
        raise ValueError(
            f"screen in {name!r} holds Python objects (pickled data, dtype {dtype}), not "
            f"numbers; expected {allowed}"
        )
    if not np.issubdtype(dtype, np.floating):
        raise ValueError(f"screen in {name!r} has dtype {dtype}; expected {allowed}")
    if len(shape) != 2:
        plural = "" if len(shape) == 1 else "s"
        raise ValueError(
            f"screen in {name!r} has {len(shape)} dimension{plural}, shape {shape}; "
            f"expected {allowed}"
        )
    if shape[0] < min_shape[0] or shape[1] < min_shape[1]:
        raise ValueError(f"screen in {name!r} has shape {shape}; expected {allowed}")
    needed = int(np.prod(shape)) * dtype.itemsize
    if size - data_start < needed:
        raise ValueError(
            f"screen file {name!r} is truncated: its header announces a {shape} {dtype} array "
            f"of {needed} bytes, the file holds {size - data_start}; expected {allowed}"
        )
    return int(shape[0]), int(shape[1])


def load_screen(path: str | PathLike, min_shape: tuple[int, int]) -> np.ndarray:
    """Load a user phase screen from a ``.npy`` file.

    The file must hold a real, finite, 2-D floating-point array of phase in radians
    for r0 = 1 pixel (the normalisation of
    :func:`~curvao.atmosphere.phase_screens.make_phase_screen`: structure function
    ``6.88 (r/px)^(5/3)``), laid out as ``(rows, cols)`` with the wind
    along the columns, at least ``min_shape`` (see :func:`screen_file_shape`).

    Parameters
    ----------
    path : str or path-like
        ``.npy`` file (no pickles).
    min_shape : tuple of int
        Smallest allowed ``(rows, cols)``.

    Returns
    -------
    ndarray of float64, shape (rows, cols)

    Raises
    ------
    ValueError
        If the file is missing or unreadable, or the array is not as described.
    """
    screen_file_shape(path, min_shape)
    allowed = _screen_allowed(min_shape)
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise ValueError(
            f"screen file {str(path)!r} could not be read ({err}); expected {allowed}"
        ) from err
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"screen in {str(path)!r} has NaN or infinite values; expected {allowed}")
    return np.asarray(arr, dtype=np.float64)
