# ksztri measure config of the act_dr6_like_lmax5000 analysis (every other key: the paper's baseline).
{lmax: 5000}
