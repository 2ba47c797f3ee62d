"""`mecaplan study`: many worlds through the service pipeline on Dask, and their report."""
