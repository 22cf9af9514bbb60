name: segtopo
display_name: segtopo
contributions:
  commands:
    - id: segtopo.get_reader
      title: Open a segtopo output folder
      python_name: segtopo.napari_plugin._reader:get_reader
    - id: segtopo.review_widget
      title: Review and correct segmentations
      python_name: segtopo.napari_plugin._widget:ReviewWidget
  readers:
    - command: segtopo.get_reader
      filename_patterns: ["*"]
      accepts_directories: true
  widgets:
    - command: segtopo.review_widget
      display_name: Review and correct
