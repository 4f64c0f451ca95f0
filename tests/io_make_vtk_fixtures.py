"""Regenerate the tiny VTK fixtures ``tests/io_*.vti`` / ``tests/io_*.vtk`` with the real VTK (needs ``vtk``).

Run ``python tests/io_make_vtk_fixtures.py`` from the repository root. The files let the tests check the
pure-Python VTK readers of `warpvh.io` against files VTK itself wrote, without VTK installed.
Every scalar fixture holds `expected()`: dims (5, 4, 3), spacing (0.5, 1, 2), extent starting at (1, 0, 2)
and origin (1, 2, 3), so voxel [0, 0, 0] sits at (1.5, 2, 7).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SPACING = (0.5, 1.0, 2.0)
ORIGIN = (1.0, 2.0, 3.0)
EXTENT = (1, 5, 0, 3, 2, 4)  # x0 x1 y0 y1 z0 z1
FIRST_POINT = (1.5, 2.0, 7.0)


def expected(dtype=np.int16) -> np.ndarray:
    """The [z, y, x] array every scalar fixture holds (shape (3, 4, 5))."""
    values = np.arange(60, dtype=np.float64).reshape(3, 4, 5) * 7 - 100
    return values.astype(dtype)


def _image(vtk, array: np.ndarray, ncomp: int = 1):
    from vtk.util.numpy_support import numpy_to_vtk

    image = vtk.vtkImageData()
    image.SetExtent(*EXTENT)
    image.SetSpacing(*SPACING)
    image.SetOrigin(*ORIGIN)
    flat = array.reshape(-1, ncomp) if ncomp > 1 else array.ravel()
    arr = numpy_to_vtk(flat, deep=True)
    arr.SetName("values")
    image.GetPointData().SetScalars(arr)
    return image


def main() -> None:
    import vtk

    variants = {
        # name: (data mode, compressed, header type, encode appended)
        "io_ascii.vti": ("ascii", False, 32, False),
        "io_b64_zlib_u32.vti": ("binary", True, 32, False),
        "io_b64_plain_u64.vti": ("binary", False, 64, False),
        "io_app_raw_zlib_u64.vti": ("appended", True, 64, False),
        "io_app_b64_plain_u32.vti": ("appended", False, 32, True),
    }
    for name, (mode, compressed, header, encode) in variants.items():
        writer = vtk.vtkXMLImageDataWriter()
        writer.SetFileName(str(HERE / name))
        writer.SetInputData(_image(vtk, expected(np.int16)))
        getattr(writer, f"SetDataModeTo{mode.capitalize()}")()
        writer.SetHeaderTypeToUInt32() if header == 32 else writer.SetHeaderTypeToUInt64()
        if compressed:
            writer.SetCompressorTypeToZLib()
            writer.SetBlockSize(48)  # several blocks and a partial last one
        else:
            writer.SetCompressorTypeToNone()
        writer.SetEncodeAppendedData(encode)
        writer.Write()

    writer = vtk.vtkXMLImageDataWriter()
    writer.SetFileName(str(HERE / "io_vector.vti"))
    writer.SetInputData(_image(vtk, np.repeat(expected(np.float32)[..., None], 3, axis=-1), ncomp=3))
    writer.Write()

    for name, binary in (("io_ascii.vtk", False), ("io_binary.vtk", True)):
        writer = vtk.vtkStructuredPointsWriter()
        writer.SetFileName(str(HERE / name))
        writer.SetInputData(_image(vtk, expected(np.float32)))
        writer.SetFileTypeToBinary() if binary else writer.SetFileTypeToASCII()
        writer.Write()


if __name__ == "__main__":
    main()
