"""Chapter 4: the 625-pose grid, its free-fall dataset, k-means clustering, the curriculum task and the
per-cluster / single / curriculum policy job."""
