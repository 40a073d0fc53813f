"""Chapter 4 clustering: the pose grid, the free-fall pose dataset, K-means and the silhouette scan."""
