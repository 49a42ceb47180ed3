# w64u2-imahac-tuned.yaml with one gradient step per update round (num_updates: 1) instead
# of two: half the update time per env step, against the env steps the learners need more.
base: w64u2-imahac-tuned.yaml
algo:
  num_updates: 1
