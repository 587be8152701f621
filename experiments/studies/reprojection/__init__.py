"""studies/reprojection"""
