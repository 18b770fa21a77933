# The built-in synthetic world with people (VHI): `data=synthetic` whose validation and test worlds put a
# person at cars with an opened door, trunk or bonnet (people_fraction of them, at most max_people per
# image) and bystanders beside cars without interacting (in bystander_fraction of the images, 1 to
# max_bystanders each: persons with keypoints and no interaction record), and whose splits keep the person
# category with its keypoints and interaction records in the targets. Training people come from the
# on-the-fly edits: use it with augment=vus_vhi.
defaults:
  - synthetic
  - _self_
world:
  people_fraction: 0.8      # probability that a test car with an opened part gets an interacting person
  max_people: 2             # interacting people per image at most
  bystander_fraction: 0.6   # probability that a test image gets bystanders
  max_bystanders: 2         # then 1..max_bystanders of them (uniform), each beside a different car
val_world:
  people_fraction: 0.8
  max_people: 2
  bystander_fraction: 0.6
  max_bystanders: 2
train:
  keep_categories: [1, 2, 3]
val:
  keep_categories: [1, 2, 3]
test:
  keep_categories: [1, 2, 3]
