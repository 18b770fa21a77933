# The built-in synthetic world with people (VHI): `data=synthetic` whose validation and test worlds put a
# person at cars with an opened door, trunk or bonnet (people_fraction of them, at most max_people per
# image), and whose splits keep the person category with its keypoints and interaction records in the
# targets. Training people come from the on-the-fly edits: use it with augment=vus_vhi.
defaults:
  - synthetic
  - _self_
world:
  people_fraction: 0.8
  max_people: 2
val_world:
  people_fraction: 0.8
  max_people: 2
train:
  keep_categories: [1, 2, 3]
val:
  keep_categories: [1, 2, 3]
test:
  keep_categories: [1, 2, 3]
