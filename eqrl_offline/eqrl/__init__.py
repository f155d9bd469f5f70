"""eqrl"""
