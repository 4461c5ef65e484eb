# Selection strategy at a fixed N: does reranking beat choosing the first or a random candidate?
name: strategy
episodes: 100
n_values: [16]
strategies: [first, random, feasibility, consensus, scorer, reranker, oracle]
x_axis: strategy
threshold: 0.0  # abstention off: the study measures the ranking (abstention is a separate safety choice)
