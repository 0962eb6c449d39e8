# The 26 object categories of HMS (Kurenkov et al. 2021, and the authors' code).
# key: category id as used by the storage priors; label: the detector's class label text
# (what the model reads as the object's label word vector).
categories:
  action_figures: {label: action figure}
  board_games: {label: board game}
  canned_food: {label: canned food}
  coffee: {label: coffee}
  computer: {label: computer}
  cooking: {label: cooking ingredient}
  cups: {label: cup}
  dairy: {label: dairy}
  drinks: {label: drink}
  formal: {label: formal shoe}
  fruit: {label: fruit}
  hair: {label: hair product}
  hardware: {label: hardware}
  hats: {label: hat}
  medicine: {label: medicine}
  pans: {label: pan}
  plating: {label: plate}
  protein: {label: protein}
  sandals: {label: sandal}
  snacks: {label: snack}
  sports: {label: sports shoe}
  tools: {label: tool}
  towels: {label: towel}
  toys: {label: toy}
  veggies: {label: vegetable}
  video_games: {label: video game}
