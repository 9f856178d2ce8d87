name: napari-eht-vp
display_name: EHT virtual particles
visibility: public
categories: ["Measurement", "Image Processing", "Visualization"]
contributions:
  commands:
    - id: napari-eht-vp.get_reader
      python_name: napari_eht_vp._napari.reader:get_reader
      title: Open EHT recording, tracks CSV or run folder
    - id: napari-eht-vp.write_tracks
      python_name: napari_eht_vp._napari.writer:write_tracks
      title: Save tracks as the tidy tracks CSV
    - id: napari-eht-vp.write_points
      python_name: napari_eht_vp._napari.writer:write_points
      title: Save points (virtual particles, pillars) as CSV
    - id: napari-eht-vp.make_sample_data
      python_name: napari_eht_vp._napari.sample_data:make_sample_data
      title: Synthetic contracting EHT
    - id: napari-eht-vp.setup_widget
      python_name: napari_eht_vp._napari.widgets.setup:SetupWidget
      title: "1. Setup: ROI, pillars, virtual particles"
    - id: napari-eht-vp.track_widget
      python_name: napari_eht_vp._napari.widgets.track:TrackWidget
      title: "2. Track virtual particles and pillars"
    - id: napari-eht-vp.model_widget
      python_name: napari_eht_vp._napari.widgets.model:ModelWidget
      title: "3. Mechanical model"
    - id: napari-eht-vp.fit_widget
      python_name: napari_eht_vp._napari.widgets.fit:FitWidget
      title: "4. Fit and diagnose"
  readers:
    - command: napari-eht-vp.get_reader
      accepts_directories: true
      filename_patterns: ["*.tif", "*.tiff", "*.TIF", "*.TIFF", "*.avi", "*.AVI", "*.mp4", "*.MP4", "*.mov", "*.MOV", "*.csv"]
  writers:
    - command: napari-eht-vp.write_tracks
      layer_types: ["tracks"]
      filename_extensions: [".csv"]
      display_name: EHT tracks CSV
    - command: napari-eht-vp.write_points
      layer_types: ["points"]
      filename_extensions: [".csv"]
      display_name: EHT points CSV
  sample_data:
    - command: napari-eht-vp.make_sample_data
      key: synthetic_eht
      display_name: Synthetic contracting EHT (with ground truth)
  widgets:
    - command: napari-eht-vp.setup_widget
      display_name: "1. Setup"
    - command: napari-eht-vp.track_widget
      display_name: "2. Track"
    - command: napari-eht-vp.model_widget
      display_name: "3. Model"
    - command: napari-eht-vp.fit_widget
      display_name: "4. Fit and diagnose"
