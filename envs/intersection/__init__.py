"""AV intersection task (the paper's Sec. VI-B): the ego crosses an uncontrolled junction past three cars.

task.make_intersection_task builds the Task; scene holds the walls; pretrain fits theta0 by BC.
"""
