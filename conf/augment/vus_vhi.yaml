# VUS editing plus VHI people (the paper's "+VHI" data): the settings of vus.yaml, and a person
# interacting with an opened door (get_in/get_out), trunk (place/remove_luggage) or bonnet
# (repair_engine) of an edited car with probability p_human. Bystanders stand or walk beside cars
# (closed ones, and opened ones clear of the opened part) without interacting, so that next to a car is
# not interacting with it: person labels without an interaction record, the negatives of VHI. People are
# labels (category 3, COCO keypoints, interaction); the detector's targets keep cars only (data
# keep_categories).
defaults:
  - vus
  - _self_

edit:
  p_human: 0.5           # probability that an edited car with an opened door/trunk/bonnet gets a person
  max_humans: 2          # people per image at most
  p_bystander: 0.5       # probability that an image gets bystanders (edited or not)
  max_bystanders: 2      # then 1..max_bystanders of them (uniform), each beside a different car
