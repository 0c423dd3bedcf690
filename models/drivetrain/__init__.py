"""A DC motor driving a load through a gear and an elastic shaft, built from acausal library
components, speed-controlled by a PI loop of library blocks, with experiments and a report
(installed as ``toolkit.models.drivetrain``, registered as the model package ``drivetrain``)."""
