/* Calls the no_std core from C: exit status 0 iff the pole length came out right. */
#include <stdio.h>
float physalpaca_nostd_check(void);
int physalpaca_nostd_estimator(float out[2]);
int main(void) {
    float l = physalpaca_nostd_check();
    printf("no_std core, f32: inverse-ls pole length %.4f m (truth 0.9)\n", l);
    float p[2] = {0.0f, 0.0f};
    int rc = physalpaca_nostd_estimator(p);
    printf("no_std core, f32, shipped adaptive model: m_p %.4f kg, l %.4f m after 50 steps (truth 0.3, 0.9)\n", p[0], p[1]);
    int ok = l > 0.88f && l < 0.92f && rc == 0 && p[0] > 0.27f && p[0] < 0.33f && p[1] > 0.81f && p[1] < 0.99f;
    return ok ? 0 : 1;
}
