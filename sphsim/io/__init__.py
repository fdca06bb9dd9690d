"""Stage 3, files: the HDF5 run file written during a run (writer, with its XDMF sidecar:
xdmf), read back (reader), continued (resume), and exported (export: VTK for ParaView and
Blender). docs/output-format.md describes the format."""
