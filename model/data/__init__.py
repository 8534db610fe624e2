"""Multi-view data: synthetic renders, real-dataset loaders, the crop path and collation."""
