# Storage priors, train split: ported from the HMS authors' table (shared/reference/storage_priors.csv).
# Per container: label, probability that it is absent from a house, room probabilities (sum to 1),
# and per named shelf the object categories on its left half, right half or whole width.
containers:
  anomaly_boardgames_pantry:
    label: pantry
    absent_prob: 0.7
    rooms: {living_room: 0.6, bedroom: 0.2, closet: 0.2}
    shelves:
      upper_shelf:
        whole: [board_games]
  anomaly_canned_shelves:
    label: shelves
    absent_prob: 0.8
    rooms: {kitchen: 0.7, bedroom: 0.1, garage: 0.2}
    shelves:
      lower_shelf:
        left: [canned_food]
  anomaly_coffee_fridge:
    label: fridge
    absent_prob: 0.8
    rooms: {kitchen: 0.5, living_room: 0.1, bedroom: 0.3, garage: 0.1}
    shelves:
      lower_shelf:
        whole: [coffee]
  anomaly_fruit_cabinet:
    label: cabinet
    absent_prob: 0.7
    rooms: {living_room: 0.75, bedroom: 0.1, closet: 0.1, garage: 0.05}
    shelves:
      upper_shelf:
        left: [fruit]
  bedroom_pantry:
    label: pantry
    absent_prob: 0.5
    rooms: {living_room: 0.2, bedroom: 0.8}
    shelves:
      lower_shelf:
        right: [snacks]
  boardgames_shelves:
    label: shelves
    absent_prob: 0.4
    rooms: {living_room: 0.8, bedroom: 0.1, closet: 0.1}
    shelves:
      upper_shelf:
        whole: [board_games]
  clothes_cabinet:
    label: cabinet
    absent_prob: 0.0
    rooms: {bedroom: 0.1, closet: 0.8, garage: 0.1}
    shelves:
      lower_shelf:
        left: [sandals]
        right: [sports]
      upper_shelf:
        left: [formal]
        right: [hats]
  cooking_cabinet:
    label: cabinet
    absent_prob: 0.0
    rooms: {kitchen: 0.9, closet: 0.1}
    shelves:
      lower_shelf:
        left: [pans]
        right: [tools]
  hardware_shelves:
    label: shelves
    absent_prob: 0.0
    rooms: {closet: 0.4, garage: 0.6}
    shelves:
      lower_shelf:
        left: [computer]
        right: [hardware]
  kitchen_fridge:
    label: fridge
    absent_prob: 0.0
    rooms: {kitchen: 0.95, bedroom: 0.025, garage: 0.025}
    shelves:
      upper_shelf:
        left: [dairy]
        right: [canned_food]
      middle_shelf:
        left: [fruit]
        right: [veggies]
  kitchen_pantry:
    label: pantry
    absent_prob: 0.0
    rooms: {kitchen: 0.8, closet: 0.2}
    shelves:
      upper_shelf:
        left: [coffee]
        right: [protein]
      lower_shelf:
        left: [cooking]
  kitchenware_shelves:
    label: shelves
    absent_prob: 0.0
    rooms: {kitchen: 0.9, closet: 0.1}
    shelves:
      upper_shelf:
        left: [plating]
        right: [cups]
  medicine_cabinet:
    label: cabinet
    absent_prob: 0.2
    rooms: {bedroom: 0.1, bathroom: 0.9}
    shelves:
      upper_shelf:
        left: [medicine]
        right: [hair]
  medicine_shelves:
    label: shelves
    absent_prob: 0.5
    rooms: {bedroom: 0.1, bathroom: 0.9}
    shelves:
      upper_shelf:
        left: [medicine]
  minifridge:
    label: fridge
    absent_prob: 0.5
    rooms: {living_room: 0.1, bedroom: 0.1, garage: 0.8}
    shelves:
      lower_shelf:
        whole: [canned_food]
  soda_fridge:
    label: fridge
    absent_prob: 0.5
    rooms: {kitchen: 0.1, bedroom: 0.45, garage: 0.45}
    shelves:
      lower_shelf:
        whole: [drinks]
  soda_pantry:
    label: pantry
    absent_prob: 0.3
    rooms: {kitchen: 0.8, bedroom: 0.1, garage: 0.1}
    shelves:
      lower_shelf:
        whole: [drinks]
  towel_shelves:
    label: shelves
    absent_prob: 0.1
    rooms: {bedroom: 0.1, bathroom: 0.6, garage: 0.3}
    shelves:
      upper_shelf:
        whole: [towels]
  toys_cabinet:
    label: cabinet
    absent_prob: 0.4
    rooms: {living_room: 0.1, bedroom: 0.8, closet: 0.1}
    shelves:
      upper_shelf:
        left: [action_figures]
        right: [toys]
  videogames_cabinet:
    label: cabinet
    absent_prob: 0.3
    rooms: {living_room: 0.1, bedroom: 0.8, closet: 0.1}
    shelves:
      upper_shelf:
        whole: [video_games]
