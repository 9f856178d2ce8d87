"""The napari plugin: reader, writer, sample data and the guided-workflow widgets.

Thin shells over :mod:`napari_eht_vp.core`: every computation calls the same core function
as the ``eht-vp`` command line, in a worker thread; layers are made on the main thread.
"""
