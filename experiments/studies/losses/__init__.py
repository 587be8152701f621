"""studies/losses"""
