# ksztri measure config of the act_dr6_like_baseline analysis (every other key: the paper's baseline).
{}
