name: napari-eht-vp
display_name: EHT virtual particles
contributions:
  commands: []
