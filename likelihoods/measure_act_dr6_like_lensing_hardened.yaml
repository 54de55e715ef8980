# ksztri measure config of the act_dr6_like_lensing_hardened analysis (every other key: the paper's baseline).
{hardening: lensing}
