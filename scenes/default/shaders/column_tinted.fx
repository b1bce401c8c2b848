// The column with the bluish stone: column.fx's materials, with its own PRT material (3), so the
// baked column of material 1 is alone in its simulation and its instances are exact (an
// instance's transfer would carry a neighbour's shadow along with its rotation).
/*PRT
PrtReceiver3 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cStone)
PrtBlocker0 DiffuseCoef(cStone)
*/

float3 cStone <string UIWidget = "Color";> = {0.82, 0.8, 0.76};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
