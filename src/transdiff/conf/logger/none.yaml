# no logger (metrics.json is still written)
