# Success rate vs the number of candidates N for random choice, the reranker and the oracle.
name: n_candidates
episodes: 100
n_values: [1, 2, 4, 8, 16, 32]
strategies: [random, consensus, reranker, oracle]
x_axis: n
threshold: 0.0  # abstention off: the study measures the ranking (abstention is a separate safety choice)
