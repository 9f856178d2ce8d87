"""Screenshots of the four workflow widgets in a real napari viewer on the synthetic sample.

Run headless with::

    xvfb-run -a python scripts/screenshots.py [--out docs/screenshots] [--method tvl1]

It drives the same public widget methods a user triggers with the mouse (Setup: ROI, grid;
Track: Run; Model: Simulate; Fit: Run loop), waits for each worker, and saves
``setup.png``, ``track.png``, ``model.png``, ``fit.png`` (window incl. docks, downscaled and
palette-quantised to stay small).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def _wait(app, runner, timeout_s=600.0):
    t0 = time.monotonic()
    while runner.running:
        app.processEvents()
        time.sleep(0.02)
        if time.monotonic() - t0 > timeout_s:
            raise TimeoutError(f"{runner.status.text()} did not finish in {timeout_s} s")
    for _ in range(20):
        app.processEvents()
        time.sleep(0.01)
    if runner.last_state != "done":
        raise RuntimeError(f"task ended with {runner.last_state}: {runner.status.text()}")


def _save(viewer, app, path: Path, max_width: int = 1400, colors: int = 192):
    from PIL import Image

    for _ in range(30):
        app.processEvents()
        time.sleep(0.01)
    arr = viewer.window.screenshot(path=None, canvas_only=False, flash=False)
    img = Image.fromarray(np.asarray(arr)[..., :3])
    if img.width > max_width:
        img = img.resize((max_width, round(img.height * max_width / img.width)), Image.LANCZOS)
    img = img.quantize(colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, optimize=True)
    print(f"{path}: {img.width}x{img.height}, {path.stat().st_size / 1024:.0f} KB")


def _only(viewer, dock_names, keep):
    """Show only the dock widget ``keep`` (and the plot dock) on the right."""
    for name, dock in dock_names.items():
        dock.setVisible(name in keep)


def main(argv=None):
    import napari
    from qtpy.QtWidgets import QApplication

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "screenshots"))
    ap.add_argument("--method", default="tvl1", choices=["tvl1", "dis", "farneback"])
    ap.add_argument("--size", default="1500x980")
    args = ap.parse_args(argv)
    out = Path(args.out)
    w, h = (int(v) for v in args.size.split("x"))

    viewer = napari.Viewer(title="napari-eht-vp")
    app = QApplication.instance()
    viewer.window.resize(w, h)
    viewer.open_sample("napari-eht-vp", "synthetic_eht")
    img = viewer.layers["synthetic EHT"]
    rec_params = L_params(img)

    docks = {}
    dock, setup = viewer.window.add_plugin_dock_widget("napari-eht-vp", "1. Setup")
    docks["setup"] = dock
    setup.pillar_form._fields["stiffness_uN_per_um"].none_box.setChecked(False)
    setup.stiffness.setValue(2.0)
    setup.apply_metadata()
    setup.set_roi(rec_params.roi_polygon())
    setup.generate_grid()
    _wait(app, setup.runner)
    viewer.layers.selection.active = viewer.layers["virtual particles"]
    viewer.reset_view()
    _save(viewer, app, out / "setup.png")

    dock, track = viewer.window.add_plugin_dock_widget("napari-eht-vp", "2. Track")
    docks["track"] = dock
    _only(viewer, docks, {"track"})
    method = track.flow_form.editor("method")
    method.setCurrentIndex(method.findData(args.method))
    track.run()
    _wait(app, track.runner)
    points = viewer.layers["virtual particles"]
    sel = {i for i in range(len(points.data)) if points.features["row"].iloc[i] == 2 and points.features["col"].iloc[i] in (3, 10, 16)}
    points.selected_data = sel
    viewer.dims.current_step = (int(np.argmax(track.plot.force.force_uN)), *viewer.dims.current_step[1:])
    viewer.layers.selection.active = viewer.layers["VP tracks"]
    points.visible = False
    viewer.reset_view()
    viewer.scene.camera.zoom = viewer.scene.camera.zoom * 4.0  # motion is ~1-2 px: zoom in
    viewer.scene.camera.center = (400.0, 620.0)  # µm: the tissue near the left pillar
    _save(viewer, app, out / "track.png")
    points.visible = True
    viewer.reset_view()

    dock, model = viewer.window.add_plugin_dock_widget("napari-eht-vp", "3. Model")
    docks["model"] = dock
    _only(viewer, docks, {"model"})
    track.plot_dock.setVisible(False)
    p = model.params()
    model.form.set_value(p.replace(twitch=p.twitch.replace(onset_s=0.05, rate_hz=2.0)))
    model.simulate()
    _wait(app, model.runner)
    _save(viewer, app, out / "model.png")

    from napari_eht_vp.core.fit import DiagnoseOptions, FitOptions

    dock, fit = viewer.window.add_plugin_dock_widget("napari-eht-vp", "4. Fit and diagnose")
    docks["fit"] = dock
    _only(viewer, docks, {"fit"})
    fit.fit_form.set_value(FitOptions(max_rows=3, max_cols=8, max_nfev=20))
    fit.diag_form.set_value(DiagnoseOptions(max_effects=1, n_refit=1, max_nfev=10))
    fit.run()
    _wait(app, fit.runner)
    viewer.layers["model nodes"].visible = False
    viewer.layers["virtual particles"].visible = False
    viewer.layers["VP tracks"].visible = False
    viewer.dims.current_step = (int(np.argmax(track.plot.force.force_uN)), *viewer.dims.current_step[1:])
    viewer.layers.selection.active = [lyr for lyr in viewer.layers if lyr.name.startswith("residual")][0]
    fit.scroll.verticalScrollBar().setValue(fit.scroll.verticalScrollBar().maximum())
    viewer.reset_view()
    viewer.scene.camera.zoom = viewer.scene.camera.zoom * 1.5
    _save(viewer, app, out / "fit.png")
    viewer.close()


def L_params(img):  # noqa: N802 - tiny helper
    """The synthetic parameters stored by the sample-data contribution."""
    from napari_eht_vp._napari._layers import eht_meta
    from napari_eht_vp.core.synthetic import SyntheticParams

    return SyntheticParams.from_dict(eht_meta(img.metadata)["synthetic"])


if __name__ == "__main__":
    main()
