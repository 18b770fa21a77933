# VUS editing settings (augment.edit.sampler.EditConfig, field for field). The data configs read
# ${augment.edit}; `augment=none` trains on unedited sources.
edit:
  p_edit: 0.5            # probability that an eligible car is edited
  max_edits: 4           # edited cars per image at most
  parts: [bonnet, trunk, door_fl, door_fr, door_bl, door_br]
  max_parts: 2           # an edited car opens 1..max_parts movable parts
  angle_fraction: [0.35, 1.0]   # opening angle as a fraction of the part's angle_range_deg
  p_movable: 0.85
  p_lights: 0.3
  light_events: [turn_left, turn_right, stop, hazard]
  lamp_emission: [1.5, 6.5]   # a lit lamp's radiance, drawn per event, in units of the image's white
  min_area: 1500         # visible pixels of a car (at pixels_at_width)
  min_visible_rate: 0.5  # ApolloCar3D visible_rate
  min_visible_fraction: 0.6
  max_truncation: 0.25   # fraction of the projected box outside the image
  min_part_pixels: 30
  min_lamp_pixels: 4
  pixels_at_width: null  # image width the pixel thresholds are given at (null: the source image's own)
  warp: inverse          # inverse | forward_knn (the paper's eqs. 1-4)
  interior: gray         # gray (paper) | dark | patch
  envmap: image          # image | none (the paper's "w/o env. map" ablation)
  bilateral: true
  gray: 72
  relight: true          # relight the moved outer side for its new orientation (with envmap=image)
  grain: true            # top up the sensor noise of the synthesised pixels to the source image's level
