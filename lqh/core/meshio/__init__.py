"""Mesh file formats, one module per format.

Each format module has ``read(data, where) -> (V, F)``, which parses the bytes
of a file and raises a one-line :class:`~lqh.errors.MeshError` through
``where`` (a :class:`~lqh.core.meshio.text.Where`), and ``chunks(V, F)``, which
yields the bytes of the file. :func:`lqh.core.mesh.read_mesh` and
:func:`lqh.core.mesh.write_mesh` dispatch on the extension through
:data:`READERS` and :data:`WRITERS` and add the checks shared by all formats.
"""
from lqh.core.meshio import obj, off, ply, stl

#: Parser of each extension: ``read(data: bytes, where) -> (V, F)``.
READERS = {".obj": obj.read, ".off": off.read, ".ply": ply.read, ".stl": stl.read}

#: Writer of each extension: ``chunks(V, F)`` yields the file's bytes.
WRITERS = {".obj": obj.chunks, ".off": off.chunks, ".ply": ply.chunks, ".stl": stl.chunks}
