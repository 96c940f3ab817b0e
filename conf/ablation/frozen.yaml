# @package _global_
# Learner frozen at its initial weights Ŵc(0), Ŵa(0): the value of the online learning.
controller:
  freeze: true
