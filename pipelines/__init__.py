"""End-to-end jobs: MuJoCo tasks (sim), closed-loop evaluation, reproduction of the paper's tables."""
