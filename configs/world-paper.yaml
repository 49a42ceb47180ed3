# The box counts the paper trained with (Table 2: 100 small, 100 big); everything else default.
# No fleet ships 200 boxes in 1000 steps here, so episodes end by truncation: compare Scores.
world:
  max_small: 100
  max_big: 100
